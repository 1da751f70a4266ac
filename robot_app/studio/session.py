"""The studio: record takes, learn, execute and push, live on one simulated arm.

Threads and processes of one studio:

- the *physics loop* (the caller's thread, `Studio.run`): between executions it is a
  `robot_app.teleop.realtime.TeleopSession` (the same real-time core, recorder and demo writer
  as ``record --source browser``) with `PageInput` as its front end; an execution leaves
  that session and runs a `live.LiveExecutor` (the controller of ``execute``), then a new
  session takes over where the pen was left;
- the *server* threads (`server.StudioServer`) hand page messages to `Studio.on_message`;
- one *I/O thread* plans executions (the checks and the field's own rollout of ``execute``),
  reads the takes and moves the goal, so that neither the loop nor the page waits;
- two *worker processes* (`jobs.Worker`): one learns, one writes runs and renders videos.

Page messages (JSON): ``pointer`` (``kind`` down/move/up, ``u``, ``v`` board m), ``mode``
(``name`` record/execute), ``learn`` (``replace``: replace a newer model file), ``delete``
(``index`` of a take), ``goal`` (``u``, ``v``), ``stop``, ``video`` (``folder`` of a run).
"""

import json
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_app.errors import UserError
from robot_app.io.atomic import write_json_atomic
from robot_app.modes.execute import VIDEO_FPS, VIDEO_SIZE
from robot_app.studio.live import TickStamps
from robot_app.teleop import core
from robot_app.teleop.web import parse_message

RUN_ID_BASE = 1_000_000  # live views of executions carry episode ids from here (takes count from 0)
TAP_MAX_M = 0.01  # in execute mode, a pointer down and up within this distance is a click, m
GHOST_SPACING_M = 0.002  # takes are sent to the page as polylines with vertices this far apart, m
ROLLOUT_SPACING_M = 0.002  # ... and the field's own rollout too, m
TIME_LIMIT_S = 30.0  # longest field phase of a studio execution, s


@dataclass(frozen=True)
class StudioRequest:
    """Everything the studio mode was asked for."""

    skill: str = "studio"  # folder under demos_root, model models_root/<skill>.pt, runs studio_<skill>_NNN
    host: str = "127.0.0.1"  # interface to bind
    port: int = 0  # port (0: a free one)
    calibration_path: Path = Path("calibration/board.json")
    demos_root: Path = Path("demos")
    models_root: Path = Path("models")
    runs_root: Path = Path("runs")
    preset: str = "tuned"  # learn's default preset
    seed: int = 0  # seed of training
    trace: Path = None  # write the loops' tick stamps and the learn/run events here at exit (benchmarks, tests)
    progress: bool = True  # progress bar of a calibration made at start
    force: bool = False  # only for `ensure_calibration`: the studio never replaces a calibration
    video_size: tuple = VIDEO_SIZE  # review videos rendered on request: frame (width, height), px
    video_fps: int = VIDEO_FPS  # ... and their frame rate

    def __post_init__(self):
        if not self.skill or "/" in self.skill or self.skill.startswith("."):
            raise UserError(f"--skill {self.skill!r}: expected a plain folder name")

    @property
    def model_path(self) -> Path:
        return Path(self.models_root) / f"{self.skill}.pt"

    @property
    def folder(self) -> Path:
        return Path(self.demos_root) / self.skill


@dataclass(frozen=True)
class Execution:
    """A planned execution: where it starts, the field it runs, the field's own path from there."""

    start_board_m: np.ndarray
    field: object  # BoardField
    rollout_board_m: np.ndarray  # (K, 2)
    run_id: int


class PageInput:
    """The physics loop's front end while no execution runs: the page's pointer events, in order.

    The teleop core does the rest, as for the drawing pad: pointer down places the pen without
    recording, the take follows the pointer's path, pointer up ends and saves it. `leave`
    makes the session end (``quit``) as soon as no take is in progress. Every poll (one per
    tick) is stamped (`live.TickStamps`).
    """

    pointer_source = "browser"  # the source recorded for the takes

    def __init__(self, on_view):
        self.on_view = on_view
        self.lock = threading.Lock()
        self.incoming = []
        self.down = False  # the pointer is down on the board
        self.view = None
        self.leave = threading.Event()
        self.stamps = TickStamps()

    def push(self, event) -> None:
        with self.lock:
            self.incoming.append(event)

    @property
    def busy(self) -> bool:
        """A take is being placed, drawn or finished."""
        return self.down or (self.view is not None and self.view.recording)

    def poll(self) -> list:
        self.stamps.stamp()
        with self.lock:
            out, self.incoming = self.incoming, []
        for ev in out:
            if ev.kind in ("down", "up"):
                self.down = ev.kind == "down"
        if self.leave.is_set() and not self.busy:
            out.append(core.Command("quit"))
        return out

    def show(self, view) -> None:
        self.view = view
        self.on_view(view)

    def close(self) -> None:
        pass


def tick_figures(stamps) -> dict:
    """A loop's longest tick interval and tick CPU time (ms) and the share of its wall time it
    waited for a CPU (other programs running)."""
    e, c, d = (np.asarray(x, dtype=float) for x in (stamps.epoch_s, stamps.cpu_s, stamps.delay_s))
    if len(e) < 2:
        return {}
    return {"tick_gap_max_ms": 1e3 * float(np.diff(e).max()), "tick_cpu_max_ms": 1e3 * float(c.max()),
            "cpu_wait_fraction": float(d[1:].sum() / (e[-1] - e[0]))}


def model_is_newer(model_path, takes_folder, known_mtime) -> bool:
    """Whether Learn must ask before replacing `model_path`: it exists, is newer than every take
    of `takes_folder`, and is not the file this studio wrote or loaded (`known_mtime`)."""
    from robot_app.io.demos import demo_files

    path = Path(model_path)
    if not path.is_file():
        return False
    mtime = path.stat().st_mtime
    takes = demo_files(takes_folder, include_partial=True) if Path(takes_folder).is_dir() else []
    return mtime != known_mtime and mtime > max((f.stat().st_mtime for f in takes), default=0.0)


def decimated(points, spacing_m: float) -> list:
    """A board polyline (K, 2) as a short JSON list for the page (vertices `spacing_m` apart, 10 um)."""
    from robot_app.robot.paths import decimate

    return decimate(np.asarray(points, dtype=float).reshape(-1, 2), spacing_m).round(5).tolist()


def warm_field_kernels(preset: str) -> None:
    """Load torch and the compiled field kernel now (seconds), not when the first model arrives.

    The kernel's first call in a process loads it from Numba's cache while holding the
    interpreter, which would stall the live loop; an untrained network of the same preset
    has the same types, so one call with it is enough.
    """
    from robot_app.ds import config as cfgmod
    from robot_app.ds.model import LyapunovDS, LyapunovNet

    mc = cfgmod.from_dict(cfgmod.ModelConfig, {**cfgmod.to_dict(cfgmod.get_preset(preset).model), "dim": 2})
    model = LyapunovDS(LyapunovNet(mc).double(), np.zeros(2), np.ones(2), "m")
    model.velocity(np.full((1, 2), 0.1))
    model.velocity(np.full((4, 2), 0.1))


class Studio:
    """One studio session on a calibrated board (see the module docstring).

    Parameters
    ----------
    req : StudioRequest
    cal : Calibration
    scene_config : SceneConfig
    camera : ViewProcess, optional
        The camera view of the arm (started early by the mode; JPEGs for the page).
    """

    def __init__(self, req: StudioRequest, cal, scene_config, camera=None):
        from robot_app.modes.record import RecordRequest, episode_info, session_meta
        from robot_app.io.calibration import file_sha256
        from robot_app.robot.kinematics import PandaKinematics
        from robot_app.sim.executor import ExecuteConfig
        from robot_app.sim.recorder import RecordConfig
        from robot_app.studio.live import Hand
        from robot_app.studio.server import StudioServer
        from robot_app.teleop.realtime import RealtimeConfig

        self.req, self.cal, self.scene_config, self.camera = req, cal, scene_config, camera
        self.board = cal.board
        self.kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)  # the physics loop's
        self.plan_kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)  # the I/O thread's
        self.record_config = RecordConfig(sim_hz=scene_config.sim_hz)
        self.rt = RealtimeConfig()
        self.exec_config = ExecuteConfig(time_limit_s=TIME_LIMIT_S)
        rec = RecordRequest(source="browser", skill=req.skill, demos_root=req.demos_root,
                            calibration_path=req.calibration_path, host=req.host, port=req.port)
        self.writer_meta = session_meta(rec, req.skill, cal, self.record_config, self.kin)
        cal_sha = file_sha256(req.calibration_path)
        self.episode_info = lambda: episode_info("browser", rec, cal_sha)
        self.input = PageInput(self._on_view)
        self.hand, self.stop_execution, self.closing = Hand(), threading.Event(), threading.Event()
        self.mode, self.running, self.learning = "record", False, False
        self.model = self.field = self.next_execution = None
        self.model_mtime = None  # mtime of the model file this studio wrote or loaded
        self.down_at = None  # execute mode: where the pointer went down while idle
        self.saved_seen, self.runs = 0, 0
        self.trace = {"loops": [], "learn": [], "runs": []}
        self.io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="robot_app-studio-io")
        self.server = StudioServer(self._hello, self.on_message, req.host, req.port, camera)
        self.learner = self.jobs = None

    # ----- start and end ---------------------------------------------------------------------
    def start_workers(self) -> None:
        """The worker processes, behind the live loop (call from the loop's thread, before `run`)."""
        from robot_app.studio.jobs import WORKER_NICE_BEHIND, Worker, raise_loop_priority

        self.trace["loop_priority_raised"] = raised = raise_loop_priority()
        nice = 0 if raised else WORKER_NICE_BEHIND
        self.learner, self.jobs = Worker("learn", warm="learn", nice=nice), Worker("runs", warm="sim", nice=nice)
        self.relay = threading.Thread(target=self._relay_progress, name="robot_app-studio-learn", daemon=True)
        self.relay.start()

    def close(self) -> None:
        self.closing.set()
        self.io.shutdown(wait=True, cancel_futures=True)
        self.server.close()
        if self.learner is not None:
            self.relay.join(timeout=2.0)
            self.learner.close(abandon=True)
        if self.jobs is not None:
            self.say("finishing the runs being saved")
            self.jobs.close(abandon=False)
        if self.req.trace is not None:
            write_json_atomic(self.req.trace, self.trace)

    def _background(self, fn, *args) -> None:
        """Run `fn(*args)` in the I/O thread; a failure is one line on the terminal and the page."""
        def guarded():
            try:
                fn(*args)
            except Exception as e:  # noqa: BLE001  (the studio goes on; the person is told)
                self.say(f"{fn.__name__.strip('_').replace('_', ' ')} failed: {' '.join(str(e).split()) or repr(e)}",
                         "err")

        self.io.submit(guarded)

    def say(self, text: str, kind: str = "", run_id: int = None) -> None:
        """Status line: the terminal now, every page's ``#status`` (`run_id`: of the execution it is about)."""
        print(text, file=sys.stderr, flush=True)
        self.server.publish("status", {"text": text, "kind": kind, **({} if run_id is None else {"run_id": run_id})})

    def _hello(self) -> dict:
        return {"board_size_m": self.board.size_m.tolist(), "skill": self.req.skill, "mode": self.mode}

    # ----- the physics loop ----------------------------------------------------------------------
    def run(self, q_start) -> None:
        """Run the physics loop until Ctrl-C (SIGINT / SIGTERM): takes, executions, takes ... ."""
        from robot_app.io.demos import DemoWriter
        from robot_app.sim.scene import Scene
        from robot_app.teleop.realtime import TeleopSession

        with Scene(self.scene_config) as scene, DemoWriter(self.req.folder, self.writer_meta) as writer:
            scene.set_joint_state(q_start)
            scene.set_pen_board_collision(False)
            self._hold_pen(scene)
            self._background(self._publish_takes)
            self._load_existing_model()
            while True:
                session = TeleopSession(scene, self.kin, self.board, self.record_config, self.rt, writer,
                                        self.episode_info, [self.input], log=self._session_line)
                self.saved_seen = 0
                self.input.stamps = TickStamps()
                try:
                    session.run()
                finally:
                    self.trace["loops"].append({"kind": "teleop", "tick_s": 1.0 / self.record_config.rate_hz,
                                                **self.input.stamps.as_dict(), "overruns": session.result.overruns})
                job, self.next_execution = self.next_execution, None
                self.input.leave.clear()
                if job is not None:
                    self._execute(scene, job)
                    self._hold_pen(scene)

    def _hold_pen(self, scene) -> None:
        """Teaching mode: the arm compliant, the virtual hand holding the pen where it is."""
        scene.set_compliant(True)
        scene.grab_pen(self.record_config.hand_max_force_n)

    def _session_line(self, text: str) -> None:
        if text.startswith(("saved ", "not saved")):
            self.say(text, "err" if text.startswith("not saved") else "")
        else:
            print(text, file=sys.stderr, flush=True)

    def _on_view(self, view) -> None:
        self.server.show(view)
        if self.camera is not None:
            self.camera.poll()
            self.camera.show(view)
        if view.saved != self.saved_seen:  # a take was saved: the list and the ghosts change
            self.saved_seen = view.saved
            self._background(self._publish_takes)

    def _execute(self, scene, job: Execution) -> None:
        from robot_app.modes.execute import ExecuteRequest
        from robot_app.studio.jobs import save_run_job
        from robot_app.studio.live import LiveExecutor, StopExecution

        scene.release_pen()
        self.stop_execution.clear()
        ex = LiveExecutor(scene, self.kin, self.board, job.field, self.exec_config, self.hand, self._on_view,
                          job.run_id, self.stop_execution, display_hz=self.rt.display_hz)
        self.running = True
        self.say("running", run_id=job.run_id)
        wall0, outcome = time.perf_counter(), None
        try:
            outcome = ex.execute_from(job.start_board_m)
        except StopExecution:
            self.say("stopped: the execution was not saved", run_id=job.run_id)
        finally:
            self.running = False
            self.hand.set(None)
            wall_s = time.perf_counter() - wall0
            pacer = ex.pacer
            self.trace["loops"].append({"kind": "execute", "tick_s": ex.dt_s, **pacer.stamps.as_dict(),
                                        "overruns": pacer.overruns})
        if outcome is None:
            return
        if outcome["converged"]:
            self.say(f"converged in {outcome['time_to_converge_s']:.1f} s, {outcome['final_error_m'] * 1e3:.2f} mm "
                     f"from the goal; saving the run", "ok", job.run_id)
        else:
            self.say(f"did not converge within {TIME_LIMIT_S:g} s ({outcome['final_error_m'] * 1e3:.1f} mm from the "
                     f"goal); saving the run", "err", job.run_id)
        arrays = ex.log.arrays()
        arrays["t_s"] = arrays["t_s"] - arrays["t_s"][0]
        sim_s = pacer.ticks * ex.dt_s
        timing = {"simulated_s": sim_s, "wall_s": wall_s, "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
                  "overruns": pacer.overruns, **tick_figures(pacer.stamps),
                  "pushes_live": len(outcome["pushes"])}
        goal = job.field.goal_board_m
        req = ExecuteRequest(model_path=self.req.model_path, starts=(tuple(job.start_board_m.tolist()),),
                             start_labels=("click",), goal=tuple(goal.tolist()),
                             scale=job.field.placement.scale_m_per_unit, calibration_path=self.req.calibration_path,
                             runs_root=self.req.runs_root, name=f"studio_{self.req.skill}", time_limit_s=TIME_LIMIT_S,
                             video=False)
        self.trace["runs"].append({"epoch_s": time.time(), "converged": bool(outcome["converged"]), **timing})
        future = self.jobs.submit(save_run_job, req, arrays, outcome, job.rollout_board_m, timing)
        future.add_done_callback(self._run_saved)

    def _run_saved(self, future) -> None:
        try:
            out = future.result()
        except Exception as e:  # noqa: BLE001  (any failure of the writer process is reported on the page)
            self.say(f"the run could not be saved: {' '.join(str(e).split())}", "err")
            return
        st = out["start"]
        name = Path(out["folder"]).name
        self.server.publish("run", {"folder": out["folder"], "name": name, "converged": st["converged"],
                                    "failures": st.get("failures", []), "final_error_mm": st["final_error_mm"],
                                    "time_to_converge_s": st["time_to_converge_s"]})
        if st["converged"]:
            self.say(f"converged in {st['time_to_converge_s']:.1f} s, {st['final_error_mm']:.2f} mm from the goal; "
                     f"saved {out['folder']}", "ok")
        else:
            why = "; ".join(st.get("failures") or []) or f"{st['final_error_mm']:.1f} mm from the goal"
            self.say(f"did not converge: {why}; saved {out['folder']}", "err")

    # ----- page messages -------------------------------------------------------------------------
    def on_message(self, msg: dict) -> None:
        kind = msg.get("type")
        if kind == "pointer":
            event = parse_message(json.dumps(msg), self.board.size_m)
            if event is not None:
                self._pointer(event)
        elif kind == "mode" and msg.get("name") in ("record", "execute"):
            self._set_mode(msg["name"])
        elif kind == "learn":
            self._learn(bool(msg.get("replace", False)))
        elif kind == "goal":
            point = parse_message(json.dumps({**msg, "type": "pointer", "kind": "move"}), self.board.size_m)
            if point is not None and point.p_board_m is not None:
                self._background(self._move_goal, np.asarray(point.p_board_m))
        elif kind == "stop" and self.running:
            self.stop_execution.set()
        elif kind == "video" and isinstance(msg.get("folder"), str):
            self._video(msg["folder"])
        elif kind == "delete" and isinstance(msg.get("index"), int):
            self._background(self._delete_take, msg["index"])

    def _pointer(self, event) -> None:
        if self.mode == "record":
            self.input.push(event)
            return
        if self.running:  # a person's hand on the pen
            self.hand.set(None if event.kind == "up" else event.p_board_m)
            return
        if event.kind == "down":
            self.down_at = None if event.p_board_m is None else np.asarray(event.p_board_m)
        elif event.kind == "up" and self.down_at is not None:
            start, self.down_at = self.down_at, None
            if event.p_board_m is None or np.linalg.norm(np.asarray(event.p_board_m) - start) <= TAP_MAX_M:
                self._background(self._plan, start)

    def _set_mode(self, name: str) -> None:
        if name == self.mode:
            return
        if self.input.busy:
            self.say("finish the take first (lift the pen)", "err")
            return
        if self.running:
            self.stop_execution.set()
        self.mode = name
        self.server.publish("mode", {"name": name})
        self.say("draw a take: pen down, draw, pen up" if name == "record" else
                 "click on the board: the robot runs the field from there" if self.field is not None else
                 "learn a field first (Learn)")

    # ----- takes ------------------------------------------------------------------------------------
    def _publish_takes(self) -> None:
        """The skill's takes (`list_demos`) and their pen paths (the ghosts) -> every page."""
        from robot_app.io.demos import list_demos, read_demo, read_meta

        takes = []
        if self.req.folder.is_dir():
            rows = list_demos(self.req.folder)
            rate = read_meta(self.req.folder)["sample_rate_hz"] if rows else None
            for row in rows:
                points = []
                if row["problem"] is None:
                    try:
                        points = decimated(read_demo(row["path"], rate)["p_board_m"], GHOST_SPACING_M)
                    except UserError as e:  # deleted or spoilt since it was listed
                        row["problem"] = str(e)
                takes.append({k: row[k] for k in ("index", "file", "partial", "duration_s", "path_length_m",
                                                  "problem")} | {"points": points})
        self.server.publish("takes", {"takes": takes})

    def _delete_take(self, index: int) -> None:
        """The delete button: `delete_demos` (all or nothing, under the skill's lock), then the new list."""
        from robot_app.io.demos import delete_demos

        if self.input.busy:
            self.say("lift the pen first: a take is in progress", "err")
            return
        try:
            deleted = delete_demos(self.req.folder, [index], wait=False)
        except UserError as e:
            self.say(f"not deleted: {' '.join(str(e).split())}", "err")
            return
        self.say(f"deleted {', '.join(p.name for p in deleted)}")
        self._publish_takes()

    # ----- learning ---------------------------------------------------------------------------------
    def _learn(self, replace_newer: bool) -> None:
        from robot_app.io.demos import demo_files
        from robot_app.studio.jobs import learn_job

        if self.learning:
            return
        path = self.req.model_path
        if not (self.req.folder.is_dir() and demo_files(self.req.folder)):
            self.server.publish("learn", {"state": "error", "text": "draw a take first"})
            return
        if model_is_newer(path, self.req.folder, self.model_mtime) and not replace_newer:
            self.server.publish("ask", {"text": f"{path} is newer than your takes and was not written here. "
                                                f"Replace it?"})
            return
        self.learning = True
        self.field = None  # the old field is not run while its successor is shown and certified
        t0 = time.time()
        self.trace["learn"].append({"start_epoch_s": t0})
        self.server.publish("learn", {"state": "running", "text": f"training '{self.req.preset}' on "
                                                                   f"{len(demo_files(self.req.folder))} take(s)"})
        future = self.learner.submit(learn_job, path, self.req.folder, self.req.preset, self.req.seed, True,
                                     self.board.size_m.tolist())
        future.add_done_callback(self._learned)

    def _relay_progress(self) -> None:
        """Training-log rows and lines from the learn worker -> the page, as they come."""
        last = {}
        while not self.closing.is_set():
            msg = self.learner.messages(0.5)
            if msg is None:
                continue
            if msg["type"] == "field":  # trained, not yet certified: shown, not yet run
                self._publish_field(msg["png"], msg["extent"], msg["goal_board_m"])
                continue
            if msg["type"] == "progress":
                last = msg
            text = msg["text"] if msg["type"] == "line" else None
            self.server.publish("learn", {"state": "running", **{k: v for k, v in last.items() if k != "type"},
                                          **({"text": text} if text else {})})

    def _learned(self, future) -> None:
        from robot_app.board_model import default_placement, load_board_model
        from robot_app.robot.field import BoardField

        entry = self.trace["learn"][-1]
        try:
            out = future.result()
            if "error" in out:
                raise UserError(out["error"])
            model = load_board_model(self.req.model_path, allow_uncertified=True)
        except Exception as e:  # noqa: BLE001  (a failed training is reported on the page, the studio goes on)
            self.learning = False
            entry.update(end_epoch_s=time.time(), error=str(e))
            self.server.publish("learn", {"state": "error", "text": " ".join(str(e).split())})
            return
        self.model_mtime = self.req.model_path.stat().st_mtime
        self.model = model
        self.field = BoardField(model, default_placement(model)) if out["passed"] else None
        self.server.publish("certificate", {"passed": out["passed"], "failed_checks": out["failed_checks"],
                                            "text": out["text"]})
        entry.update(end_epoch_s=time.time(), train_s=out.get("train_s"), passed=out["passed"])
        self.learning = False
        self.server.publish("learn", {"state": "done", "text": f"learned in {entry['end_epoch_s'] - entry['start_epoch_s']:.1f} s"})

    def _publish_field(self, png: bytes, extent, drawn_goal) -> None:
        self.server.publish_file("/field.png", png, "image/png")
        self.server.publish("field", {"extent": list(extent), "drawn_goal": list(drawn_goal),
                                      "goal": list(drawn_goal), "version": time.time()})

    def _load_existing_model(self) -> None:
        """A certified model of the skill already on disk is the field from the start (drawn in the I/O thread)."""
        from robot_app.board_model import default_placement, load_board_model
        from robot_app.robot.field import BoardField

        path = self.req.model_path
        if not path.is_file():
            return
        try:
            model = load_board_model(path, allow_uncertified=False)
        except UserError as e:
            self.say(f"not using {path}: {e}", "err")
            return
        self.model, self.model_mtime = model, path.stat().st_mtime
        self.field = BoardField(model, default_placement(model))
        self._background(self._draw_loaded_field)

    def _draw_loaded_field(self) -> None:
        from robot_app.ds.stability import format_certificate
        from robot_app.studio.fieldview import field_overlay_png

        png, extent = field_overlay_png(self.field, self.board.size_m)
        self._publish_field(png, extent, self.field.goal_board_m.tolist())
        cert = self.model.certificate
        self.server.publish("certificate", {"passed": bool(cert["passed"]), "failed_checks": cert.get("failed_checks", []),
                                            "text": format_certificate(cert)})

    # ----- executions -------------------------------------------------------------------------------
    def _plan(self, start) -> None:
        """Check a clicked start as ``execute`` does; queue the execution (the loop picks it up)."""
        from robot_app.sim.executor import plan

        field = self.field
        if field is None:
            self.say("wait for the certificate: the field runs once it has passed" if self.learning else
                     "learn a field first: the certificate must pass before the robot runs it", "err")
            return
        if self.running or self.next_execution is not None:
            return
        try:
            _, _, rollouts, _ = plan(self.plan_kin, self.board, field, start[None], self.exec_config)
        except UserError as e:
            self.say(f"cannot start there: {e}", "err")
            return
        self.runs += 1
        job = Execution(np.asarray(start, dtype=float), field, rollouts[0], RUN_ID_BASE + self.runs)
        self.server.publish("rollout", {"run_id": job.run_id, "points": decimated(rollouts[0], ROLLOUT_SPACING_M),
                                        "start": job.start_board_m.tolist()})
        self.next_execution = job
        self.input.leave.set()

    def _move_goal(self, goal) -> None:
        from robot_app.board_model import default_placement
        from robot_app.robot.field import BoardField
        from robot_app.sim.executor import check_point

        if self.field is None:
            self.say("learn a field first, then move its goal", "err")
            return
        try:
            check_point(self.plan_kin, self.board, goal, "the goal")
        except UserError as e:
            self.say(f"goal not moved: {e}", "err")
            self.server.publish("goal", {"goal": self.field.goal_board_m.tolist()})
            return
        self.field = BoardField(self.model, default_placement(self.model, goal=tuple(goal.tolist())))
        self.server.publish("goal", {"goal": self.field.goal_board_m.tolist()})
        self.say(f"goal moved to ({goal[0] * 1e3:.0f}, {goal[1] * 1e3:.0f}) mm")

    def _video(self, folder: str) -> None:
        from robot_app.studio.jobs import video_job

        path = Path(folder)
        if path.parent.resolve() != Path(self.req.runs_root).resolve() or not (path / "log.npz").is_file():
            return
        self.say(f"rendering the video of {path.name} (in the background)")

        def done(future):
            try:
                out = future.result()
            except Exception as e:  # noqa: BLE001
                self.say(f"video of {path.name} failed: {' '.join(str(e).split())}", "err")
                return
            self.server.publish("video", {"folder": out["folder"], "file": out["video"]})
            self.say(f"wrote {out['video']}")

        self.jobs.submit(video_job, str(path), tuple(self.req.video_size), self.req.video_fps).add_done_callback(done)

