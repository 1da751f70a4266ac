"""Fitting by name: the Lyapunov DS presets and the baselines behind one call."""

from robot_app.ds import config as cfgmod
from robot_app.errors import UserError

BASELINES = ("seds", "clfdm")
ALIASES = {"lyapunov": "tuned"}  # the method name of the Lyapunov DS stands for its default preset


def method_names() -> list:
    """Lyapunov presets (tuned, accurate, faithful, paper, linear) then the baselines."""
    return list(cfgmod.PRESETS) + list(BASELINES)


def canonical(name: str) -> str:
    """'lyapunov' -> 'tuned'; other names unchanged."""
    return ALIASES.get(name, name)


def check_method(name: str, overrides=()) -> None:
    """Raise `UserError` for an unknown method or overrides it cannot take."""
    name = canonical(name)
    if name in BASELINES:
        if overrides:
            raise UserError(f"--set applies to the Lyapunov presets, not to '{name}'")
        return
    if name not in cfgmod.PRESETS:
        raise UserError(f"unknown method '{name}'; choose from {', '.join(method_names() + list(ALIASES))}")
    cfgmod.get_preset(name, overrides)


def fit(name: str, trajectories, units: str, seed: int = 0, overrides=(), log_path=None,
        progress: bool = True, provenance=None, on_progress=None, check=None):
    """Fit method `name` to demonstrations; returns a model with the shared interface.

    `on_progress` receives the Lyapunov presets' training-log rows as they are made
    (`robot_app.ds.train.train`); the baselines do not call it. `check(model)`, if given,
    returns the model's certificate, which the model keeps (the Lyapunov presets run it on each
    of their side-by-side candidates and prefer one that passes).
    """
    name = canonical(name)
    check_method(name, overrides)
    if name == "seds":
        from robot_app.baselines.seds import fit_seds
        model = fit_seds(trajectories, seed=seed, units=units, progress=progress)
    elif name == "clfdm":
        from robot_app.baselines.clfdm import fit_clfdm
        model = fit_clfdm(trajectories, seed=seed, units=units, progress=progress)
    else:
        from robot_app.ds.train import train
        preset = cfgmod.get_preset(name, overrides)
        preset.train.seed = seed
        return train(trajectories, preset, units, log_path=log_path, progress=progress, provenance=provenance,
                     on_progress=on_progress, check=check)
    model.provenance = {**(model.provenance or {}), **(provenance or {})}
    if check is not None:
        model.certificate = check(model)
    return model
