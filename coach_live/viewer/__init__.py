"""The real-time viewer: renders :class:`~coach_live.model.Feedback` (expert above, learner below,
ghost, arrows, timing colours, HUD) in a glfw window or offscreen.  See ``docs/viewer.md``.

Modules: ``geometry`` (unit meshes), ``camera`` (orbit camera, projection, picking), ``scene``
(Feedback → what to draw, no GL), ``owntime`` (the expert in its own time), ``renderer`` (the
one renderer), ``hud``, ``controls``, ``sources`` (live, session, compare), ``app`` (window
loop), ``headless`` (EGL snapshots).
"""
