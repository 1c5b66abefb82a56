"""Window checks, run by test_viewer_window.py in its own process under xvfb-run.

Opens the real glfw window, renders a learner with one displaced joint, then feeds the app's
own glfw callbacks synthetic events (as a user's click would arrive) and reads the window's
pixels back.  Prints one line per check; exits 1 on the first failure.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _viewer_util import feedback, green_mask, in_viewport, real_pose  # noqa: E402


def main() -> int:
    import glfw

    from coach_live.viewer.app import ViewerApp
    from coach_live.viewer.controls import Panel
    from coach_live.viewer.sources import Timeline

    joints, expert = real_pose()
    learner = expert.copy()
    e = joints.index("r_elbow")
    learner[e] += np.array([0.0, 0.0, 0.3])
    app = ViewerApp(Timeline([feedback(joints, expert, learner, seq=0), feedback(joints, expert, learner, seq=120)],
                             "recorded"), size=(800, 600))
    win = app.window

    def frame() -> np.ndarray:
        app.draw_frame()
        w, h = app.size()
        raw = app.ctx.screen.read(components=3, alignment=1)
        return np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)[::-1]

    def greens(img: np.ndarray) -> int:
        return int(in_viewport(green_mask(img), app.renderer.views["learner"].viewport).sum())

    def click(x: float, y: float) -> None:
        app.on_cursor(win, x, y)
        app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
        app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)

    def check(name: str, ok: bool, detail: object = "") -> None:
        print(f"{'ok' if ok else 'FAIL'} {name} {detail}", flush=True)
        if not ok:
            sys.exit(1)

    before = greens(frame())
    check("arrow drawn", before > 50, before)
    x, y = app.renderer.views["learner"].project(learner[e])[0]
    click(x, y)
    hidden = greens(frame())
    check("click on joint hides its arrow", hidden == 0 and "r_elbow" in app.state.hidden_joints, hidden)
    click(x, y)
    check("second click shows it again", greens(frame()) > 50)
    # a click on empty floor changes nothing
    click(5, 5)
    check("click on background ignored", greens(frame()) > 50 and not app.state.hidden_joints)
    # drag the slider to its right end: sensitivity 0.5 m removes the 0.3 m arrow
    panel = Panel(*app.size())
    tx, ty, tw, th = panel.slider_track()
    app.on_cursor(win, tx + 2, ty + th / 2)
    app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
    app.on_cursor(win, tx + tw + 20, ty + th / 2)
    app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
    check("slider drag sets sensitivity", abs(app.state.sensitivity - 0.5) < 1e-9, app.state.sensitivity)
    check("arrow below sensitivity hidden", greens(frame()) == 0)
    # level buttons and keys
    lx, ly, lw, lh = panel.level_buttons()["limb"]
    click(lx + lw / 2, ly + lh / 2)
    check("level button", app.state.level == "limb", app.state.level)
    tx, ty, tw, th = panel.timeline_track()
    app.source.paused = True
    click(tx + 0.75 * tw, ty + th / 2)
    check("timeline click scrubs", abs(app.source.t - 0.75) < 0.02, app.source.t)
    app.on_char(win, ord("?"))
    check("? shows help", app.state.show_help)
    app.on_char(win, ord("l"))
    check("L cycles level", app.state.level == "joint", app.state.level)
    bx, by, bw, bh = panel.expert_time_button()
    click(bx + bw / 2, by + bh / 2)
    check("expert-time button: own time", app.state.expert_time == "own", app.state.expert_time)
    app.on_char(win, ord("e"))
    check("E: back to aligned", app.state.expert_time == "aligned", app.state.expert_time)
    if shutil.which("xdotool"):  # a real pointer click through the X server, end to end
        app.state.sensitivity, app.state.show_help = 0.03, False
        check("arrow back", greens(frame()) > 50)
        x, y = app.renderer.views["learner"].project(learner[e])[0]
        wid = str(glfw.get_x11_window(win))
        subprocess.run(["xdotool", "mousemove", "--window", wid, str(int(round(x))), str(int(round(y))),
                        "click", "1"], check=True, timeout=10)
        for _ in range(100):
            glfw.poll_events()
            if "r_elbow" in app.state.hidden_joints:
                break
            time.sleep(0.02)
        check("xdotool click on joint hides its arrow", greens(frame()) == 0, app.state.hidden_joints)
    else:
        print("skip xdotool click (xdotool not installed)", flush=True)
    app.close()
    live_checks(check)
    paced_run_check(check)
    return 0


def live_checks(check) -> None:
    """A live window: banner while no data, then feedback over ZeroMQ, and controls sent to a
    stand-in engine control socket (REP) as JSON."""
    import json
    import tempfile
    import threading

    import glfw
    import zmq

    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.app import ViewerApp
    from coach_live.viewer.controls import Panel
    from coach_live.viewer.sources import LiveSource

    tmp = tempfile.mkdtemp()
    fb_ep, ctl_ep = f"ipc://{tmp}/feedback", f"ipc://{tmp}/control"
    rep = zmq.Context.instance().socket(zmq.REP)
    rep.bind(ctl_ep)
    commands: list[dict] = []
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            if rep.poll(50):
                commands.append(json.loads(rep.recv()))
                rep.send(b'{"ok": true}')

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    pub = Publisher(fb_ep, bind=True)
    app = ViewerApp(LiveSource(fb_ep, control=ctl_ep), size=(800, 600))
    win = app.window
    app.draw_frame()
    check("live: banner while no data", "waiting for data" in app.info.connection, app.info.connection)
    joints, expert = real_pose()
    learner = expert.copy()
    learner[joints.index("r_wrist")] += np.array([0.0, 0.0, 0.3])
    fb = feedback(joints, expert, learner)
    for _ in range(300):
        fb.capture_ns = time.monotonic_ns()
        pub.send_feedback(fb)
        app.draw_frame()
        if app.feedback is not None:
            break
        time.sleep(0.01)
    check("live: feedback shown", app.feedback is not None and app.info.connection == "", app.info.connection)
    panel = Panel(*app.size())
    tx, ty, tw, th = panel.slider_track()
    app.on_cursor(win, tx + tw, ty + th / 2)
    app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
    app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
    lx, ly, lw, lh = panel.level_buttons()["segment"]
    app.on_cursor(win, lx + lw / 2, ly + lh / 2)
    app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
    app.on_mouse(win, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
    for _ in range(200):
        if len(commands) >= 2:
            break
        time.sleep(0.01)
    check("live: slider and level sent to the engine",
          {"cmd": "set_sensitivity", "value": 0.5} in commands and {"cmd": "set_level", "value": "segment"} in commands,
          commands)
    stop.set()
    server.join()
    app.source.close()
    app.close()
    pub.close()
    rep.close(0)
    shutil.rmtree(tmp, ignore_errors=True)


def paced_run_check(check) -> None:
    """``ViewerApp.run``, the loop a user gets: frames paced by new feedback on a live socket."""
    import tempfile
    import threading

    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.app import ViewerApp
    from coach_live.viewer.sources import LiveSource

    tmp = tempfile.mkdtemp()
    ep = f"ipc://{tmp}/feedback"
    pub = Publisher(ep, bind=True)
    joints, expert = real_pose()
    stop = threading.Event()

    def send() -> None:
        seq = 0
        while not stop.is_set():
            fb = feedback(joints, expert, expert + 0.001 * seq, seq=seq)
            fb.capture_ns = time.monotonic_ns()
            pub.send_feedback(fb)
            seq += 1
            time.sleep(0.01)  # paces a 100 Hz live stream (an engine's output rate), not a wait

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    app = ViewerApp(LiveSource(ep), size=(800, 600))
    try:
        rc = app.run(max_frames=20)
    finally:
        stop.set()
        sender.join()
        app.source.close()
        pub.close()
        shutil.rmtree(tmp, ignore_errors=True)
    check("paced run: live frames drawn and the window closed",
          rc == 0 and app.frames == 20 and app.feedback is not None and app.window is None,
          (rc, app.frames, app.feedback is not None))


if __name__ == "__main__":
    sys.exit(main())
