"""The interactive record modes: ``--source keyboard|mouse --gui`` (window) and ``--source browser`` (pad).

The view processes start first, so that the window opens while the physics world loads
(once); the terminal says ``ready`` when input is taken. Episodes go through the same
`DemoWriter` and file format as every other source.
"""

import os
import sys
import time

import numpy as np

from robot_app.errors import UserError
from robot_app.io.atomic import write_json_atomic
from robot_app.teleop.realtime import RealtimeConfig, TeleopSession
from robot_app.teleop.views import ViewProcess

WINDOW_SIZE_PX = (1024, 768)  # PyBullet window, px
WINDOW_TITLE = "robot_app record"  # the window's X title (tests and benchmarks find it by this)
CAMERA_SIZE_PX = (320, 240)  # the pad's camera view of the arm, px
CAMERA_FPS = 8.0  # the pad's camera view rate, frames/s
DISPLAY_HZ = 30.0  # LiveViews per second to the front ends, Hz
LAUNCH_S = time.perf_counter()  # module import ~ process start (the CLI imports it first), for "ready after"


def start_views(kind: str, gui: bool) -> list:
    """Start the view processes of an interactive source now (they take longest to come up).

    ``keyboard`` / ``mouse``: the PyBullet window (needs ``--gui`` and a display);
    ``browser``: the camera view of the arm that the pad shows.
    """
    from robot_app.sim import window

    if kind == "browser":
        w, h = CAMERA_SIZE_PX
        return [ViewProcess(window.camera_main, {"width": w, "height": h, "fps": CAMERA_FPS}, "camera view")]
    if not gui:
        raise UserError(f"--source {kind} is interactive: add --gui (it opens a window; needs a display)")
    if not os.environ.get("DISPLAY"):
        raise UserError("--gui needs a display (DISPLAY is not set); use --source browser on a headless machine")
    _check_display(os.environ["DISPLAY"])
    w, h = WINDOW_SIZE_PX
    return [ViewProcess(window.window_main, {"width": w, "height": h, "display_hz": DISPLAY_HZ, "title": WINDOW_TITLE},
                       "window")]


def _check_display(name: str) -> None:
    """A one-line error unless X display `name` can be opened (the window needs it, and reads its input there)."""
    from Xlib import display as xdisplay
    from Xlib import error as xerror

    try:
        xdisplay.Display(name).close()
    except (xerror.DisplayError, OSError) as e:
        raise UserError(f"--gui: cannot open the X display {name!r} ({e}); start an X server or use "
                        f"--source browser") from None


def view_spec(cal, scene_config, q_start, tick_s: float, folder) -> dict:
    """The cell as the views draw it (worked out here, so a view imports neither SciPy nor
    Pinocchio), the physics tick (s), and the skill's saved demos as references."""
    from robot_app.robot.kinematics import ARM_JOINTS
    from robot_app.sim.scene import board_box, pen_urdf_path

    return {"T_world_board": cal.board.T_world_board.tolist(), "size_m": cal.board.size_m.tolist(),
            "board_box": board_box(cal.board, scene_config.board_thickness_m), "pen_offset_m": float(cal.pen_offset_m),
            "urdf_path": str(pen_urdf_path(cal.pen_offset_m, light=True)), "arm_joints": list(ARM_JOINTS),
            "q_rad": np.asarray(q_start).tolist(), "tick_s": tick_s, **_references(folder)}


def _references(folder) -> dict:
    """The skill's last saved demo (the window's ghost) and every demo's end (its goal mark), board m."""
    from robot_app.io.demos import demo_files, read_demo

    paths = demo_files(folder) if folder.is_dir() else []
    demos = [read_demo(path)["p_board_m"] for path in paths]
    return {"ghost_board_m": demos[-1].tolist() if demos else None,
            "demo_ends_board_m": [d[-1].tolist() for d in demos]}


def _front_ends(kind: str, req, views: list, spec: dict) -> list:
    """Configure the views; for the browser, wrap the camera view in the pad's server."""
    for view in views:
        view.configure(spec)
    if kind != "browser":
        return views
    from robot_app.teleop.web import WebPad

    return [WebPad(spec["size_m"], req.host, req.port, camera=views[0], keep_inputs=req.trace is not None)]


def _wait_ready(front_ends) -> None:
    from robot_app.teleop.web import WebPad

    for fe in front_ends:
        if isinstance(fe, WebPad):  # the camera view joins when it is up: the pad works without it
            fe.start()
            for url in fe.urls:  # one per address of the machine when bound to every interface
                print(f"open {url}", flush=True)
        else:
            fe.wait_ready()


def _write_trace(path, result, front_ends) -> None:
    """Timing trace for `benchmark teleop`: every tick's wall time and pen, every input's arrival.

    An input's ``stamp_epoch_s`` is its own time stamp (the page's event time, the X server's)
    on the wall clock, or None.
    """
    inputs = []
    for fe in front_ends:
        for arrival, stamp, event in fe.inputs:
            inputs.append({"epoch_s": arrival, "stamp_epoch_s": stamp, "event": type(event).__name__,
                           **{k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(event).items()}})
    write_json_atomic(path, {"realtime_factor": result.realtime_factor, "sim_s": result.sim_s,
                             "wall_s": result.wall_s, "overruns": result.overruns,
                             "ticks": {"epoch_s": result.trace["epoch_s"], "work_s": result.trace["work_s"],
                                       "pen_board_m": np.asarray(result.trace["pen_board_m"]).tolist()},
                             "inputs": inputs, "files": [str(f) for f in result.files]})


def run_teleop_session(req, kind, folder, cal, scene_config, config, kin, writer_meta, episode_info,
                       views=None) -> dict:
    """Record episodes interactively until the user quits; returns the record summary dict.

    `views` are the already started `start_views(kind, ...)` (the CLI starts them before it
    imports the simulator); they are started here if not given, and always closed.
    """
    from robot_app.robot.ik import solve_tip_ik

    views = views if views is not None else start_views(kind, req.gui)
    front_ends = views
    try:
        rt = RealtimeConfig(teleop_speed_m_s=req.teleop_speed_m_s, draw_speed_m_s=req.draw_speed_m_s,
                            stroke_per_episode=req.stroke_per_episode, display_hz=DISPLAY_HZ)
        start = solve_tip_ik(kin, cal.board.board_to_world([0.0, 0.0]), -cal.board.normal_world)
        if not start.converged:
            raise UserError("the board centre is not reachable with the pen perpendicular; recalibrate the board")
        front_ends = _front_ends(kind, req, views, view_spec(cal, scene_config, start.q_rad,
                                                                 config.steps_per_sample / config.sim_hz, folder))
        result = _record(req, kind, folder, cal, scene_config, config, kin, writer_meta, episode_info, rt,
                         start.q_rad, front_ends)
    finally:
        for fe in front_ends:
            fe.close()
    print(f"session: {result.sim_s:.1f} s at {result.realtime_factor:.2f}x real time, "
          f"{len(result.files)} episode(s) saved", file=sys.stderr)
    return {"folder": folder, "files": result.files, "wall_s": None, "sim_s": None}


def _record(req, kind, folder, cal, scene_config, config, kin, writer_meta, episode_info, rt, q_start, front_ends):
    """The world loaded once, the pen grabbed at the board centre, then the paced session."""
    from robot_app.io import demos as demoio
    from robot_app.sim.scene import Scene
    from robot_app.signals import sigterm_as_interrupt

    with sigterm_as_interrupt(), Scene(scene_config) as scene, \
            demoio.DemoWriter(folder, writer_meta, force=req.force) as writer:
        scene.set_joint_state(q_start)  # the world was built once, by Scene()
        scene.set_pen_board_collision(False)
        scene.set_compliant(True)
        scene.grab_pen(config.hand_max_force_n)
        session = TeleopSession(scene, kin, cal.board, config, rt, writer, episode_info, front_ends)
        _wait_ready(front_ends)
        print(f"ready after {time.perf_counter() - LAUNCH_S:.1f} s: {_instructions(kind)}", file=sys.stderr,
              flush=True)
        try:
            return session.run()
        finally:
            if req.trace is not None:
                _write_trace(req.trace, session.result, front_ends)


def _instructions(kind: str) -> str:
    from robot_app.teleop.core import HELP_TEXT

    if kind == "browser":
        return ("draw on the page: pen down places the pen, pen up saves the take; Start / Stop / Discard / Redo / "
                "Quit there (Ctrl-C here saves and quits)")
    return HELP_TEXT
