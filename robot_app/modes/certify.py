"""`certify` mode: recompute a model's stability certificate and store it, sealed to its weights.

The certificate is computed as `learn` computes it (the model's demonstrations from its
provenance, the seed it was trained with) and written into the model file atomically, with the
digest that ties it to the weights (`robot_app.io.models`). A model whose file was changed after
certification, or written before certificates carried a digest, runs again once certified.
"""

from pathlib import Path

from robot_app.errors import UserError, file_error


def demonstrations_of(model, path):
    """The model's training demonstrations (trajectories), from its provenance; `UserError` if gone."""
    from robot_app.modes.learn import load_demonstrations

    prov = getattr(model, "provenance", None) or {}
    source, demos = str(prov.get("source", "")), prov.get("demos")
    if demos is not None and (not isinstance(demos, list) or not all(isinstance(i, int) for i in demos)):
        raise file_error(path, f"provenance 'demos' is {str(demos)[:40]!r}, not a list of demo numbers")
    if source.startswith("lasa:"):
        return load_demonstrations(lasa_shape=source[len("lasa:"):], demos=demos)[0]
    if source and Path(source).is_dir():
        return load_demonstrations(source_folder=source, demos=demos)[0]
    raise file_error(path, f"its demonstrations ({source[:80] or 'no source recorded'}) are not found; "
                           "certify needs them (it integrates from starts in their box)")


def certify_file(path, seed=None, print_fn=print) -> dict:
    """Recompute the certificate of the model file `path`, store it (atomically, sealed); returns it."""
    from robot_app.ds import load_model
    from robot_app.ds.stability import certify, format_certificate
    from robot_app.io.lock import folder_lock

    path = Path(path)
    with folder_lock(path, wait=False, what="another learn or certify"):
        model = load_model(path, check_digest=False)
        trajectories = demonstrations_of(model, path)
        if seed is None:
            seed = (getattr(model, "provenance", None) or {}).get("seed", 0)
            if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
                raise file_error(path, f"provenance 'seed' is {str(seed)[:20]!r}; give --seed")
        print_fn(f"certifying {path} on {len(trajectories)} demo(s), seed {seed}")
        model.certificate = certify(model, trajectories, seed=seed)
        print_fn(format_certificate(model.certificate))
        model.save(path)
    print_fn(f"wrote {path}")
    return model.certificate


def main_certify(args):
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be >= 0")
    cert = certify_file(args.model, args.seed)
    return 0 if cert["passed"] else 1
