"""Guide strokes: where the virtual hand drags the pen, as a time-parametrised board path.

Sources: LASA handwriting (scaled and placed onto the board), a user's CSV file, and optional
seeded tremor / speed variation. Pure numpy + scipy; the hand itself is `Scene.move_hand`.
"""

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_app.ds import lasa
from robot_app.errors import UserError, file_error, require_regular_file
from robot_app.sim_defaults import LASA_SCALE_M_PER_MM
from robot_app.teleop.core import INTERACTIVE_SOURCES

DEFAULT_SPEED_M_S = 0.1  # peak speed of an untimed CSV stroke, m/s
MIN_SPEED_M_S = 1e-3  # slowest --speed: 1 mm/s (1e-300 once asked for a stroke of 1e300 s)
MAX_GUIDE_SPEED_M_S = 1.0  # fastest a guide may move the pen: faster, the compliant arm lags (100 m/s: 139 mm behind)
MAX_GUIDE_S = 600.0  # longest guide stroke, s
UNTIMED_SAMPLE_S = 0.005  # resampling period of untimed strokes, s
TREMOR_MM = 0.3  # tremor amplitude at --noise 1, mm on the board
TREMOR_HZ = (5.0, 9.0)  # physiological tremor band, Hz
SPEED_VARIATION = 0.15  # relative speed variation at --noise 1


@dataclass(frozen=True)
class Guide:
    """A stroke the hand follows: board positions at strictly increasing times from 0.

    Attributes
    ----------
    source : str
        Where it came from, e.g. ``"lasa:GShape:0"`` or ``"path:stroke.csv"``.
    t_s : ndarray (G,)
        Times, s, starting at 0.
    p_board_m : ndarray (G, 2)
        Board positions (u, v), m.
    """

    source: str
    t_s: np.ndarray
    p_board_m: np.ndarray
    _interp: object = field(init=False, repr=False, compare=False)  # scipy PchipInterpolator

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        x = np.asarray(self.p_board_m, dtype=float)
        if x.ndim != 2 or x.shape[1] != 2 or t.shape != (len(x),) or len(x) < 2:
            raise UserError(f"guide {self.source}: need (G,) times and (G, 2) positions, got {t.shape} and {x.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
            raise UserError(f"guide {self.source}: contains NaN or infinite values")
        if np.any(np.diff(t) <= 0):
            raise UserError(f"guide {self.source}: times are not strictly increasing")
        if t[-1] - t[0] > MAX_GUIDE_S:
            raise UserError(f"guide {self.source}: lasts {t[-1] - t[0]:.3g} s, at most {MAX_GUIDE_S:g} s")
        peak_m_s = float(np.max(np.linalg.norm(np.diff(x, axis=0), axis=1) / np.diff(t)))
        if peak_m_s > MAX_GUIDE_SPEED_M_S:
            raise UserError(f"guide {self.source}: moves at up to {peak_m_s:.3g} m/s, faster than the arm's pen "
                            f"follows ({MAX_GUIDE_SPEED_M_S:g} m/s); slow its t_s down")
        t = t - t[0]
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "p_board_m", x)
        from scipy.interpolate import PchipInterpolator  # imported here: 2 s that interactive sources do not need

        object.__setattr__(self, "_interp", PchipInterpolator(t, x, axis=0))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def position(self, t_s) -> np.ndarray:
        """Board position(s) (..., 2) at time(s) `t_s`, held at the ends (C1 cubic, no overshoot)."""
        return self._interp(np.clip(t_s, 0.0, self.duration_s))

    def velocity(self, t_s) -> np.ndarray:
        """Board velocity (..., 2), m/s, at time(s) `t_s` (zero outside the stroke)."""
        t = np.asarray(t_s, dtype=float)
        v = self._interp.derivative()(np.clip(t, 0.0, self.duration_s))
        inside = (t >= 0.0) & (t <= self.duration_s)
        return v * inside[..., None]


# ----- sources ------------------------------------------------------------------------------
def parse_source(text: str):
    """Split a ``--source`` value into ``(kind, arg)``: lasa, path, keyboard, mouse or browser."""
    if text in INTERACTIVE_SOURCES:
        return text, None
    if text.startswith("lasa:"):
        return "lasa", text[len("lasa:"):]
    if text.lower().endswith(".csv"):
        return "path", text
    raise UserError(f"--source {text!r}: expected lasa:<Shape>[:<i>], a .csv path, keyboard, mouse or browser")


def lasa_guides(spec: str, scale_m_per_mm=LASA_SCALE_M_PER_MM, center_board_m=(0.0, 0.0)) -> list:
    """Guides of a LASA shape, ``"GShape"`` (all demos) or ``"GShape:3"`` (one demo).

    All demos of the shape share one placement: the bounding box of the whole shape is
    centred at `center_board_m` and LASA millimetres are scaled by `scale_m_per_mm`; LASA's
    own timing is kept. The board u axis is LASA's x, v its y.
    """
    name, _, index = spec.partition(":")
    if index and not index.isdigit():
        raise UserError(f"--source lasa:{spec}: demo index {index!r} is not a whole number >= 0")
    demos_all = lasa.load_shape(name)
    chosen = list(range(len(demos_all))) if not index else [int(index)]
    lasa.load_shape(name, chosen)  # validates the index
    mid_mm = lasa.bounding_box_centre(demos_all)
    guides = []
    for i in chosen:
        d = demos_all[i]
        p_board = (d.x - mid_mm) * scale_m_per_mm + np.asarray(center_board_m, dtype=float)
        guides.append(Guide(f"lasa:{name}:{i}", d.t_s, p_board))
    return guides


def _read_csv_rows(path: Path):
    require_regular_file(path, "CSV")
    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except OSError as e:
        raise file_error(path, f"cannot read ({e.strerror})")
    except (UnicodeDecodeError, csv.Error) as e:
        raise file_error(path, f"not a CSV text file ({e})")
    if not rows:
        raise file_error(path, "is empty")
    header = None
    try:
        [float(x) for x in rows[0]]
    except ValueError:
        header, rows = [h.strip() for h in rows[0]], rows[1:]
    return header, rows


def csv_guide(path, speed_m_s=DEFAULT_SPEED_M_S) -> Guide:
    """A user's stroke from a CSV file: columns ``t_s,u_m,v_m`` or ``u_m,v_m`` (header optional).

    Untimed strokes get a minimum-jerk speed profile along their arc length with peak
    speed `speed_m_s`.
    """
    path = Path(path)
    header, rows = _read_csv_rows(path)
    ncol = len(header) if header else len(rows[0]) if rows else 0
    if header and [h.lower() for h in header] not in (["t_s", "u_m", "v_m"], ["u_m", "v_m"], ["t", "u", "v"], ["u", "v"]):
        raise file_error(path, f"header {','.join(header)} is not t_s,u_m,v_m or u_m,v_m")
    if ncol not in (2, 3):
        raise file_error(path, f"has {ncol} columns, expected t_s,u_m,v_m or u_m,v_m")
    for i, r in enumerate(rows):
        if len(r) != ncol:
            raise file_error(path, f"rows do not all have {ncol} columns (data row {i + 1} has {len(r)})")
    try:
        data = np.array([[float(x) for x in r] for r in rows], dtype=float).reshape(len(rows), ncol)
    except ValueError as e:
        raise file_error(path, f"non-numeric value ({e})")
    if len(data) < 2:
        raise file_error(path, f"has {len(data)} data rows, need at least 2")
    if not np.all(np.isfinite(data)):
        raise file_error(path, "contains NaN or infinite values")
    source = str(path)
    if ncol == 3:
        if np.any(np.diff(data[:, 0]) <= 0):
            raise file_error(path, "column t_s is not strictly increasing")
        return Guide(source, data[:, 0], data[:, 1:])
    return min_jerk_guide(source, data, speed_m_s)


def min_jerk_guide(source: str, p_board_m, speed_m_s=DEFAULT_SPEED_M_S) -> Guide:
    """Time an untimed polyline (N, 2) with a minimum-jerk profile along its arc length.

    The stroke starts and ends at rest; its peak speed is `speed_m_s`.
    """
    p_board_m = np.asarray(p_board_m, dtype=float)
    seg = np.linalg.norm(np.diff(p_board_m, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 0])
    p, seg = p_board_m[keep], seg[seg > 0]
    if len(p) < 2:
        raise UserError(f"{source}: all points coincide, the stroke has zero length")
    if not MIN_SPEED_M_S <= speed_m_s <= MAX_GUIDE_SPEED_M_S:
        raise UserError(f"--speed {speed_m_s:g}: must be between {MIN_SPEED_M_S:g} and {MAX_GUIDE_SPEED_M_S:g} m/s")
    s_knots = np.concatenate([[0.0], np.cumsum(seg)])
    length = s_knots[-1]
    duration = 1.875 * length / speed_m_s  # min-jerk peak speed is 1.875 L / T
    t = np.arange(0.0, duration + UNTIMED_SAMPLE_S / 2, UNTIMED_SAMPLE_S)
    tau = t / t[-1]
    s = length * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    xy = np.column_stack([np.interp(s, s_knots, p[:, 0]), np.interp(s, s_knots, p[:, 1])])
    return Guide(source, t, xy)


def add_noise(guide: Guide, level: float, rng: np.random.Generator) -> Guide:
    """Hand tremor (5-9 Hz, `TREMOR_MM` at level 1) and a smooth speed variation, seeded.

    Both vanish at the stroke's ends, so the start and goal points are kept.
    """
    if level <= 0:
        return guide
    T = guide.duration_s
    t = np.linspace(0.0, T, max(len(guide.t_s), int(T * 200) + 1))
    envelope = np.sin(np.pi * t / T) ** 2
    # speed variation: warp w(t) = t + a T sin(2 pi k t / T) / (2 pi k), monotone since |a| < 1
    k = rng.integers(1, 4)
    a = np.clip(level * SPEED_VARIATION * rng.uniform(-1, 1), -0.9, 0.9)
    warped = t + a * T * np.sin(2 * np.pi * k * t / T) / (2 * np.pi * k)
    p = guide.position(warped)
    for axis in range(2):
        for _ in range(3):
            f = rng.uniform(*TREMOR_HZ)
            amp = level * TREMOR_MM * 1e-3 / np.sqrt(3) * rng.uniform(0.5, 1.5)
            p[:, axis] += envelope * amp * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return Guide(f"{guide.source}+noise{level:g}", t, p)
