"""`studio` mode: one browser page to record takes, learn them and run the field on the arm, live.

Order of work: the camera view process starts first (it takes longest), the calibration is
made if there is none (as `demo` does), the board centre is checked reachable, torch and the
field kernel are loaded, the worker processes start; then the link is printed and the
physics loop runs until Ctrl-C (an unfinished take is kept as a partial).
"""

import sys

from robot_app.errors import UserError
from robot_app.studio.session import StudioRequest


def run_studio(req: StudioRequest, camera=None) -> None:
    """Serve the studio until interrupted; `camera` is the camera view if already started."""
    from robot_app.modes.demo import ensure_calibration
    from robot_app.robot.ik import solve_tip_ik
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.recorder import RecordConfig
    from robot_app.sim.scene import load_calibration_for_sim
    from robot_app.studio.session import Studio, warm_field_kernels
    from robot_app.teleop.run import start_views, view_spec

    camera = camera if camera is not None else start_views("browser", False)[0]
    studio = None
    try:
        ensure_calibration(req, lambda text: print(text, file=sys.stderr, flush=True))
        cal, scene_config = load_calibration_for_sim(req.calibration_path)
        kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)
        start = solve_tip_ik(kin, cal.board.board_to_world([0.0, 0.0]), -cal.board.normal_world)
        if not start.converged:
            raise UserError("the board centre is not reachable with the pen perpendicular; recalibrate the board")
        record = RecordConfig(sim_hz=scene_config.sim_hz)  # the studio records at the recorder's tick
        camera.configure(view_spec(cal, scene_config, start.q_rad, record.steps_per_sample / record.sim_hz,
                                   req.folder))
        warm_field_kernels(req.preset)
        studio = Studio(req, cal, scene_config, camera=camera)
        studio.start_workers()
        studio.server.start()
        for url in studio.server.urls():
            print(f"open {url}", flush=True)
        print(f"ready: skill '{req.skill}' ({req.folder}/, {req.model_path}); Ctrl-C here ends the studio",
              file=sys.stderr, flush=True)
        studio.run(start.q_rad)
    except KeyboardInterrupt:
        print("studio closed", file=sys.stderr)
    finally:
        if studio is not None:
            studio.close()
        camera.close()
