"""The real-time viewer: renders :class:`~coach_live.model.Feedback` (expert beside the learner,
ghost, arrows, the expert's path, timing colours, joint angle, HUD) in a glfw window or
offscreen.  See ``docs/viewer.md``.

Modules: ``geometry`` (unit meshes), ``camera`` (orbit camera, projection, picking), ``framing``
(the view from the expert's plane of motion, presets, fit to panel), ``scene`` (Feedback → what
to draw, no GL), ``recent`` (the frames drawn before), ``angles`` (joint angles), ``owntime``
(the expert in its own time), ``renderer`` (the one renderer, and what it drew), ``hud``,
``controls``, ``sources`` (live, session, compare), ``app`` (window loop), ``headless`` (EGL
snapshots).
"""
