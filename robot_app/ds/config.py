"""Configuration of the Lyapunov DS and of its training, and the named presets."""

import math
from dataclasses import asdict, dataclass, field, fields

from robot_app.errors import UserError

ARCHITECTURES = ("invertible", "faithful")
DYNAMICS = ("learned", "linear")
SCHEDULES = ("cosine", "exponential", "constant")
SELECTIONS = ("velocity", "reproduction")
OPTIMIZERS = ("lbfgs", "adamw")  # of the frozen-g dynamics phase (every other phase uses AdamW)

# Bounds on every size a model file or --set can give, checked before anything is built or trained
# (a 200 KB file saying width=8000 once took 13.9 s and 2.6 GB before its weights were refused).
MAX_DIM = 8                # state dimension (the board is 2-D)
MAX_WIDTH = 1024           # hidden width of m1, m2 and n (the presets: 64 and 128)
MAX_DEPTH = 8              # layers of m1, m2 and n (the presets: 3)
MAX_BLOCKS = 16            # residual blocks of stage 1 (the presets: 1 to 3)
MAX_PARAMETERS = 500_000   # weights of g and n together (the default: about 22,000)
MAX_ITERATIONS = 200_000   # each training phase's iterations (the default: 1000)
MAX_SAMPLES = 100_000      # batch_size, open_samples (the presets: 0 and 300)
MAX_COPIES = 16            # tube_copies, tube_focus_copies (the presets: 1)
MAX_OPEN_EXTENT = 100.0    # open_extent, open_clearance, normalised units (the demos span [-1, 1])
MAX_STRIDE = 10_000        # stride, rollout_steps, rollout_step_samples, eval_every
MAX_CANDIDATES = 8         # candidates: fits side by side (the default: 2; accurate: 6)


@dataclass
class ModelConfig:
    """Network shape of the Lyapunov DS (paper eq. 11-15) in normalised coordinates."""

    dim: int = 2                      # state dimension d >= 2
    architecture: str = "invertible"  # "faithful": the paper's g; "invertible": Lipschitz-bounded, det(dy/dx) > 0 provably
    dynamics: str = "learned"         # "learned": eq. (13) with a network n(y); "linear": the ablation y_dot = -y
    width: int = 64                   # hidden width of m1 and m2 (the networks of g)
    depth: int = 3                    # layers (linear maps) of m1 and m2; the paper uses 3
    n_width: int = 64                 # hidden width of n
    n_depth: int = 3                  # layers of n
    n_sine_scale: float = 1.5         # > 0: n's first activation is sin, its weights drawn N(0, scale^2) (rad per normalised unit), biases U(-pi, pi); 0: n_activation throughout (the default until issue 12's ninth pass)
    n_activation: str = "tanh"        # activation of n: "tanh" (fits sharp turns far better) or "softplus" (the paper)
    blocks: int = 3                   # invertible only: residual blocks x + m1_k(x) composed in stage 1 (2 until issue 12's eighth pass)
    m1_bias: bool = True              # invertible only: biases in m1's hidden layers, using m1_k(x) - m1_k(0)
    lipschitz: float = 0.9            # invertible only: bound on each residual branch (< 1), and on stage 2's perturbation
    beta: float = 0.03                # minimum energy decay: y^T y_dot <= -beta y^T y (1/s); 0.1 bent the field where a demo decays slower (its slow start)
    smooth_projection: float = 0.03   # 0: eq. (13)'s ReLU; tau > 0: tau * softplus(./tau) >= ReLU (smooth, never dead), 1/s
    center_n: bool = True             # use n(y) - n(0) so y_dot(0) = 0 (removes the limit cycle at the goal)

    def __post_init__(self):
        for name in ("dim", "width", "depth", "n_width", "n_depth", "blocks"):
            _check_int(self, name)
        for name in ("lipschitz", "beta", "smooth_projection", "n_sine_scale"):
            _check_real(self, name)
        if not 2 <= self.dim <= MAX_DIM:
            raise UserError(f"model dim must be in 2..{MAX_DIM}, got {self.dim}")
        if max(self.width, self.n_width) > MAX_WIDTH or max(self.depth, self.n_depth) > MAX_DEPTH \
                or self.blocks > MAX_BLOCKS:
            raise UserError(f"need widths <= {MAX_WIDTH}, depths <= {MAX_DEPTH} and blocks <= {MAX_BLOCKS}; got "
                            f"{self.width}, {self.n_width}, {self.depth}, {self.n_depth}, {self.blocks}")
        if self.architecture not in ARCHITECTURES:
            raise UserError(f"architecture must be one of {ARCHITECTURES}, got '{self.architecture}'")
        if self.dynamics not in DYNAMICS:
            raise UserError(f"dynamics must be one of {DYNAMICS}, got '{self.dynamics}'")
        if min(self.width, self.n_width, self.blocks) < 1 or min(self.depth, self.n_depth) < 2:
            raise UserError("need widths >= 1, depths >= 2 and blocks >= 1; got "
                            f"{self.width}, {self.n_width}, {self.depth}, {self.n_depth}, {self.blocks}")
        if self.n_activation not in ("softplus", "tanh"):
            raise UserError(f"n_activation must be softplus or tanh, got '{self.n_activation}'")
        if not 0.0 < self.lipschitz < 1.0:
            raise UserError(f"lipschitz must be in (0, 1), got {self.lipschitz}")
        if self.smooth_projection < 0.0:
            raise UserError(f"smooth_projection must be >= 0, got {self.smooth_projection}")
        if not math.isfinite(self.n_sine_scale) or self.n_sine_scale < 0.0:
            raise UserError(f"n_sine_scale must be >= 0, got {self.n_sine_scale}")
        if not 0.0 < self.beta < math.inf:
            raise UserError(f"beta must be > 0, got {self.beta}")
        if parameter_count(self) > MAX_PARAMETERS:
            raise UserError(f"model of {parameter_count(self):,} weights (width {self.width}, depth {self.depth}, "
                            f"blocks {self.blocks}, n_width {self.n_width}, n_depth {self.n_depth}): at most "
                            f"{MAX_PARAMETERS:,}")


def _mlp_weights(sizes) -> int:
    """Weights and biases of an MLP with these layer sizes (an upper bound: every layer with a bias)."""
    return sum(a * b + b for a, b in zip(sizes, sizes[1:]))


def parameter_count(cfg: "ModelConfig") -> int:
    """About how many weights the networks of `cfg` have (m1's blocks, m2, n), computed before building them."""
    g = [cfg.dim] + [cfg.width] * (cfg.depth - 1) + [cfg.dim]
    n = [cfg.dim] + [cfg.n_width] * (cfg.n_depth - 1) + [cfg.dim]
    return (cfg.blocks + 1) * _mlp_weights(g) + _mlp_weights(n)


def _check_int(cfg, name: str) -> None:
    value = getattr(cfg, name)
    if not isinstance(value, int) or isinstance(value, bool):
        raise UserError(f"{name} must be a whole number, got {str(value)[:20]!r}")


def _check_real(cfg, name: str) -> None:
    value = getattr(cfg, name)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise UserError(f"{name} must be a finite number, got {str(value)[:20]!r}")


@dataclass
class TrainConfig:
    """Optimisation of the velocity loss (paper eq. 3)."""

    dynamics_optimizer: str = "adamw" # phase 2 with g frozen: "adamw" or "lbfgs" (full batch, strong-Wolfe line search; measured worse, see README)
    lr: float = 3e-3                  # AdamW learning rate at the start (5e-3 left NShape in a poor minimum)
    weight_decay: float = 0.0         # AdamW decoupled weight decay
    grad_clip: float = 10.0           # clip the gradient's global norm to this
    schedule: str = "cosine"          # learning-rate schedule over `iterations`
    lr_decay: float = 0.99            # exponential schedule only: factor per `decay_every` iterations
    decay_every: int = 1              # exponential schedule only
    warmup_iterations: int = 300      # phase 1 (AdamW): g alone, |g(x)| = remaining demo path length (0: skip)
    energy_lr: float = 3e-3           # phase 1's starting learning rate (1e-2 with 250 iterations measured worse)
    freeze_g: bool = True             # phase 2 trains n alone with g fixed (False: everything jointly)
    iterations: int = 1000            # phase 2: the velocity fit's maximum optimiser steps (AdamW) or loss evaluations (L-BFGS)
    rollout_iterations: int = 0       # phase 3 (AdamW, n alone, g frozen): velocity loss + y-space rollout loss (0: none)
    rollout_steps: int = 4            # phase 3: RK4 steps per window
    rollout_step_samples: int = 0     # phase 3: demo samples per RK4 step (0: `stride`); windows start every `stride` samples
    rollout_weight: float = 1.0       # phase 3: weight of the rollout loss (position error / window duration, squared)
    finetune_iterations: int = 0      # phase 4: everything jointly (after a frozen-g phase 2)
    finetune_lr: float = 5e-4         # phase 3's starting learning rate
    tube_width: float = 0.03          # phase 2: scatter of extra samples around the demos (normalised units; 0: none)
    tube_gain: float = 3.0            # phase 2: their velocity pulls back onto the demo at this rate, 1/s
    tube_copies: int = 1              # phase 2: scattered copies of each training sample (2 measured no better, 14 % slower)
    tube_focus_copies: int = 1        # phase 2: this many times the samples again, scattered around samples drawn in proportion to how far the nearest other demo is
    open_samples: int = 300           # phase 2: samples uniform over [-open_extent, open_extent]^d, at least open_clearance from every demo sample, velocity -open_rate x
    open_extent: float = 1.5          # phase 2: half-width of that box, normalised units (the demos span [-1, 1])
    open_clearance: float = 0.2       # phase 2: their least distance to a demo sample, normalised units
    open_rate: float = 0.5            # phase 2: their pull towards the goal, 1/s
    time_scaling: bool = False        # fit every demo retimed to the mean duration (velocities scaled by duration / mean)
    select_by: str = "velocity"       # phase 2's validation (best state, early stopping): "velocity" (held-out velocity loss) or "reproduction" (the demos reproduced from their starts, mean distance to the demo at the same time)
    batch_size: int = 0               # 0: full batch of the training points; else random mini-batches
    stride: int = 10                  # train on every stride-th demo sample; validate on those offset by stride // 2
    eval_every: int = 25              # iterations between validation checks (and log rows)
    patience: int = 200               # early stopping: iterations without a 0.5 % validation improvement
    min_iterations: int = 600         # never stop before this
    seed: int = 0                     # torch and sampling seed (of the first candidate; see `candidates`)
    candidates: int = 1               # fits with seeds seed * candidates + k, side by side (one process each); the one whose reproductions of the demos are closest to them (DTW) is kept
    dtype: str = "float32"            # torch dtype of training (the saved model is float64)

    def __post_init__(self):
        counts = ("iterations", "warmup_iterations", "rollout_iterations", "finetune_iterations", "batch_size",
                  "open_samples", "tube_copies", "tube_focus_copies", "stride", "rollout_steps", "rollout_step_samples",
                  "eval_every", "decay_every", "patience", "min_iterations", "seed", "candidates")
        for name in counts:
            _check_int(self, name)
        for name in ("lr", "weight_decay", "grad_clip", "lr_decay", "energy_lr", "rollout_weight", "finetune_lr",
                     "tube_width", "tube_gain", "open_extent", "open_clearance", "open_rate"):
            _check_real(self, name)
        longest = max(self.iterations, self.warmup_iterations, self.rollout_iterations, self.finetune_iterations)
        if longest > MAX_ITERATIONS:
            raise UserError(f"a training phase of {longest} iterations: at most {MAX_ITERATIONS}")
        if max(self.batch_size, self.open_samples) > MAX_SAMPLES:
            raise UserError(f"batch_size {self.batch_size}, open_samples {self.open_samples}: at most {MAX_SAMPLES}")
        if max(self.tube_copies, self.tube_focus_copies) > MAX_COPIES:
            raise UserError(f"tube_copies {self.tube_copies}, tube_focus_copies {self.tube_focus_copies}: "
                            f"at most {MAX_COPIES}")
        if max(self.open_extent, self.open_clearance, self.tube_width) > MAX_OPEN_EXTENT:
            raise UserError(f"open_extent {self.open_extent}, open_clearance {self.open_clearance}, tube_width "
                            f"{self.tube_width}: at most {MAX_OPEN_EXTENT:g} (normalised units; the demos span [-1, 1])")
        if max(self.stride, self.rollout_steps, self.rollout_step_samples, self.eval_every) > MAX_STRIDE:
            raise UserError(f"stride, rollout_steps, rollout_step_samples and eval_every: at most {MAX_STRIDE}")
        if min(self.lr, self.energy_lr, self.finetune_lr) <= 0 or self.iterations < 1 or min(self.warmup_iterations, self.finetune_iterations) < 0:
            raise UserError(f"need lr > 0 and iterations >= 1, got {self.lr}, {self.iterations}")
        if self.schedule not in SCHEDULES:
            raise UserError(f"schedule must be one of {SCHEDULES}, got '{self.schedule}'")
        if self.rollout_iterations < 0 or self.rollout_steps < 1 or self.rollout_weight < 0 or self.rollout_step_samples < 0:
            raise UserError("need rollout_iterations >= 0, rollout_steps >= 1, rollout_step_samples >= 0 and rollout_weight >= 0")
        if self.stride < 1 or self.batch_size < 0 or self.eval_every < 1 or min(self.tube_copies, self.tube_focus_copies) < 0:
            raise UserError("need stride >= 1, batch_size >= 0, eval_every >= 1, tube_copies >= 0, tube_focus_copies >= 0")
        if self.dynamics_optimizer not in OPTIMIZERS:
            raise UserError(f"dynamics_optimizer must be one of {OPTIMIZERS}, got '{self.dynamics_optimizer}'")
        if self.dynamics_optimizer == "lbfgs" and self.batch_size:
            raise UserError("the lbfgs optimizer is full-batch: use dynamics_optimizer=adamw with batch_size > 0")
        if self.open_samples < 0 or min(self.open_extent, self.open_clearance, self.open_rate) <= 0:
            raise UserError("need open_samples >= 0 and open_extent, open_clearance, open_rate > 0")
        if self.select_by not in SELECTIONS:
            raise UserError(f"select_by must be one of {SELECTIONS}, got '{self.select_by}'")
        if not 1 <= self.candidates <= MAX_CANDIDATES:
            raise UserError(f"candidates must be in 1..{MAX_CANDIDATES}, got {self.candidates}")
        if self.dtype not in ("float32", "float64"):
            raise UserError(f"dtype must be float32 or float64, got '{self.dtype}'")


@dataclass
class Preset:
    """A named pair of model and training configurations."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    description: str = ""
    learn_budget_s: float = 10.0  # median wall time of `learn --lasa SHAPE` the preset is held to (`benchmark learn`), s

    def __post_init__(self):
        if self.learn_budget_s <= 0:
            raise UserError(f"learn_budget_s must be > 0, got {self.learn_budget_s}")


def _paper_preset() -> Preset:
    # Section IV: AdamW, lr 1e-5 decayed by 0.99, 2000 iterations, mini-batches of 64;
    # the faithful g and n without the n(0) fix. The paper gives no widths: n keeps the 128 it
    # had before the default's n became 64 wide (at lr 1e-5 the narrower n scored 569 mm² on LASA, not 438),
    # and beta ("a manually designed small positive constant") keeps the 0.1 it had before the default's 0.03.
    return Preset(
        ModelConfig(architecture="faithful", center_n=False, blocks=1, n_activation="softplus", smooth_projection=0.0,
                    n_width=128, beta=0.1, n_sine_scale=0.0),
        TrainConfig(dynamics_optimizer="adamw", warmup_iterations=0, freeze_g=False, lr=1e-5, schedule="exponential", lr_decay=0.99, decay_every=20, iterations=2000,
                    batch_size=64, stride=1, patience=10**9, min_iterations=0),
        "the paper's own setting: faithful network, AdamW lr 1e-5 x 0.99, 2000 iterations of batch 64",
    )


PRESETS = {
    "tuned": lambda: Preset(
        train=TrainConfig(candidates=2),
        description="default: invertible-by-construction g, AdamW with cosine decay, full batch, a denser funnel where "
                    "the demos disagree, open-space samples heading for the goal, a decay floor of 0.03/s, three residual "
                    "blocks in g, a sine first layer in n, sized for a fast certified fit; two fits side by side (one per "
                    "core), keeping the one that reproduces the demos best"),
    "accurate": lambda: Preset(
        train=TrainConfig(candidates=6),
        description="the default's fit from six seeds (three per core), keeping the one that reproduces the demos best",
        learn_budget_s=30.0,
    ),
    "faithful": lambda: Preset(
        ModelConfig(architecture="faithful", center_n=False, blocks=1, n_activation="softplus", smooth_projection=0.0,
                    beta=0.1, n_sine_scale=0.0),
        TrainConfig(open_samples=0),  # its rows predate the default's open-space samples and sine layer
        "the paper's network exactly (no Lipschitz bounds, n(0) != 0) with the tuned optimiser",
    ),
    "paper": _paper_preset,
    "linear": lambda: Preset(
        ModelConfig(dynamics="linear", blocks=2, n_sine_scale=0.0),  # the default's g when its rows were measured (no n)
        TrainConfig(),
        "ablation y_dot = -y with the default g (two blocks) and optimiser",
    ),
}


def get_preset(name: str, overrides=()) -> Preset:
    """A fresh preset by name, with ``"model.beta=0.2"`` / ``"train.lr=1e-3"`` style overrides."""
    if name not in PRESETS:
        raise UserError(f"unknown preset '{name}'; choose from {', '.join(PRESETS)}")
    preset = PRESETS[name]()
    for text in overrides:
        apply_override(preset, text)
    return preset


def apply_override(preset: Preset, text: str) -> None:
    """Set one field from ``section.field=value`` (section: model or train), re-validating."""
    key, sep, value = text.partition("=")
    section, _, name = key.strip().partition(".")
    if not sep or section not in ("model", "train"):
        raise UserError(f"override '{text}' must look like model.beta=0.2 or train.lr=1e-3")
    cfg = getattr(preset, section)
    names = [f.name for f in fields(cfg)]
    if name not in names:
        raise UserError(f"unknown {section} setting '{name}'; known: {', '.join(names)}")
    kind = {int: int, float: float, str: str, bool: _parse_bool}[type(getattr(cfg, name))]
    try:
        setattr(preset, section, from_dict(type(cfg), {**asdict(cfg), name: kind(value.strip())}))
    except ValueError:
        raise UserError(f"override '{text}': '{value}' is not a valid {kind.__name__}")


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise ValueError(text)


def to_dict(cfg) -> dict:
    return asdict(cfg)


def from_dict(cls, d: dict):
    """Rebuild a config dataclass from a dict, rejecting unknown keys."""
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise UserError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    return cls(**d)
