"""Per-start figures of an executed run, from its log arrays (see ``summary.json``)."""

import numpy as np

PATH_SPACING_M = 2e-5  # resolution of the path-deviation measure, m


def control_step_timing(a, sel) -> dict:
    """Control-step timing over the ticks `sel` of a log (median, p95, max; field, kinematics, DLS), us."""
    us = lambda k: a[k][sel] * 1e6  # noqa: E731
    if not sel.any():
        return {}
    return {"ticks": int(sel.sum()), "median_us": float(np.median(us("step_s"))),
            "p95_us": float(np.percentile(us("step_s"), 95)), "max_us": float(np.max(us("step_s"))),
            "field_median_us": float(np.median(us("field_s"))),
            "kinematics_median_us": float(np.median(us("kinematics_s"))),
            "dls_median_us": float(np.median(us("solve_s")))}


def start_metrics(a, i, outcome, rollout, field, kin, config) -> dict:
    """Per-start figures of a run from its log arrays (see `summary.json`)."""
    from robot_app.robot.paths import path_distance, path_deviation, rollout_to_goal
    from robot_app.sim.executor import FIELD, PUSH, ROLLOUT_DT_S

    mine = a["start"] == i
    fld, push = mine & (a["phase"] == FIELD), mine & (a["phase"] == PUSH)
    idx = np.flatnonzero(fld)
    p = a["p_board_m"]
    # field-phase segments between pushes: before the first, then from each release
    breaks = [int(k) for k in np.flatnonzero(np.diff(idx) > 1) + 1]
    segments = np.split(idx, breaks)
    dev = []
    for s, seg in enumerate(segments):
        if len(seg) < 2:
            continue
        if s == 0:
            ref = rollout
        else:
            ref = rollout_to_goal(field.velocity, p[seg[0]][None], field.goal_board_m, ROLLOUT_DT_S,
                                  config.time_limit_s, config.goal_tol_m)[0]
        last = s == len(segments) - 1
        dev.append(path_deviation(p[seg], ref, PATH_SPACING_M) if last else
                   float(path_distance(p[seg], ref, PATH_SPACING_M).max()))
    ratio = np.abs(a["dq_rad_s"]) / kin.dq_max_rad_s
    out = {
        "converged": bool(outcome["converged"]),
        "final_error_mm": outcome["final_error_m"] * 1e3,
        "time_to_converge_s": outcome["time_to_converge_s"],
        "max_deviation_from_rollout_mm": max(dev) * 1e3 if dev else None,
        "rollout_duration_s": (len(rollout) - 1) * ROLLOUT_DT_S,
        "max_off_plane_mm": float(np.abs(a["w_board_m"][fld]).max() * 1e3) if fld.any() else None,
        "peak_joint_speed_ratio": float(ratio[fld].max()) if fld.any() else None,
        "peak_joint_speed_ratio_whole_start": float(ratio[mine].max()),
        "min_joint_margin_rad": float(kin.joint_margin_rad(a["q_rad"][mine]).min()),
        "control_step": control_step_timing(a, fld),
        "pushes": [{"t_s": ps.t_s, "du_m": ps.du_m, "dv_m": ps.dv_m,
                    "displacement_mm": float(np.linalg.norm(p[np.flatnonzero(push)[-1]] - p[k]) * 1e3)
                    if push.any() else None} for k, ps in outcome["pushes"]],
    }
    if push.any():
        out["max_off_plane_during_push_mm"] = float(np.abs(a["w_board_m"][push]).max() * 1e3)
    return out
