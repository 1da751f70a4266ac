"""Every reader of user files, fed truncated, bit-flipped or field-mutated files, raises only `UserError`.

Property-based (Hypothesis): from one good file per format, arbitrary truncations, byte flips
and replaced fields must either load or fail with the project's one-line error, never with
another exception (zip, pickle, EOF, decode, shape, dtype, NaN ...).
"""

import io
import os
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from robot_app.errors import UserError
from robot_app.geometry import BoardFrame, upright_board_transform
from robot_app.io import calibration as calio
from robot_app.io.atomic import npz_bytes
from robot_app.io.demos import META_NAME, SCHEMA, SCHEMA_VERSION, load_trajectories, read_demo, read_meta
from robot_app.sim_defaults import BOARD_CENTER_M, BOARD_SIZE_M, BOARD_TILT_DEG

EXAMPLES = int(os.environ.get("ROBOT_APP_FUZZ_EXAMPLES", "60"))  # more for a longer hunt
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
K = 15
RATE_HZ = 100.0
WORK = Path(tempfile.mkdtemp(prefix="robot_app_fuzz_"))


def _good_arrays() -> dict:
    t = np.arange(K) / RATE_HZ
    return {"t_s": t, "q_rad": np.zeros((K, 7)), "dq_rad_s": np.zeros((K, 7)), "tip_world_m": np.zeros((K, 3)),
            "p_board_m": np.column_stack([t, t]), "v_board_m_s": np.ones((K, 2)), "w_board_m": np.zeros(K)}


def _good_meta() -> dict:
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ,
            "episodes": [{"file": "demo_000.npz", "samples": K}]}


def _good_model_bytes() -> bytes:
    from test_execute_errors import _model_file

    path = _model_file(WORK / "good.pt", certificate={"passed": True})
    return path.read_bytes()


def _good_calibration() -> dict:
    board = BoardFrame(upright_board_transform(BOARD_CENTER_M, BOARD_TILT_DEG, 0.0), BOARD_SIZE_M)
    cal = calio.Calibration(board, 0.185, 0.002, 1e-5, 2e-5, np.eye(3) * 0.1 + board.origin_world, "touch",
                            "2026-01-01T00:00:00+00:00", board)
    calio.save_calibration(WORK / "good.json", cal)
    return json.loads((WORK / "good.json").read_text())


GOOD_NPZ = npz_bytes(_good_arrays())
GOOD_META = json.dumps(_good_meta()).encode()
GOOD_CAL = _good_calibration()


def only_user_errors(load, path):
    """Call the reader; a `UserError` is fine, success is fine, anything else fails the test."""
    try:
        load(path)
    except UserError as e:
        assert "\n" not in str(e) and str(e).startswith(str(path)), str(e)


# ----- damage to bytes ---------------------------------------------------------------------------
def damaged(good: bytes):
    """Strategy: `good` truncated at any point, and/or with a few bytes xor-ed."""
    n = len(good)
    flips = st.lists(st.tuples(st.integers(0, n - 1), st.integers(1, 255)), max_size=4)
    return st.tuples(st.integers(0, n), flips).map(lambda a: _apply(good, *a))


def _apply(good: bytes, cut: int, flips) -> bytes:
    data = bytearray(good)
    for pos, x in flips:
        data[pos] ^= x
    return bytes(data[:cut])


@FUZZ
@given(data=damaged(GOOD_NPZ))
def test_demo_npz_damaged_bytes(data):
    path = WORK / "demo_000.npz"
    path.write_bytes(data)
    only_user_errors(lambda p: read_demo(p, RATE_HZ), path)


@FUZZ
@given(data=damaged(GOOD_META))
def test_meta_json_damaged_bytes(data):
    folder = WORK / "meta_bytes"
    folder.mkdir(exist_ok=True)
    (folder / META_NAME).write_bytes(data)
    _meta_ok(folder)


def _meta_ok(folder):
    try:
        read_meta(folder)
    except UserError as e:
        assert "\n" not in str(e) and str(folder / META_NAME) in str(e)


@pytest.fixture(scope="module")
def good_model():
    return _good_model_bytes()


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_model_pt_damaged_bytes(good_model, data):
    from robot_app.ds import load_model

    path = WORK / "damaged.pt"
    path.write_bytes(data.draw(damaged(good_model)))
    only_user_errors(load_model, path)


@FUZZ
@given(data=damaged(json.dumps(GOOD_CAL).encode()))
def test_calibration_damaged_bytes(data):
    path = WORK / "board.json"
    path.write_bytes(data)
    only_user_errors(calio.load_calibration, path)


# ----- mutated fields ---------------------------------------------------------------------------
json_values = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=5),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner,
                                                                                       max_size=4), max_leaves=8)
any_array = hnp.arrays(dtype=st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.complex128, "U3"]),
                       shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=K + 1))


@FUZZ
@given(name=st.sampled_from(sorted(_good_arrays()) + ["extra"]), value=any_array | st.none())
def test_demo_npz_mutated_arrays(name, value):
    arrays = _good_arrays()
    if value is None:
        arrays.pop(name, None)
    else:
        arrays[name] = value
    path = WORK / "demo_000.npz"
    path.write_bytes(npz_bytes(arrays))
    only_user_errors(lambda p: read_demo(p, RATE_HZ), path)


def _set_path(doc, keys, value):
    node = doc
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return doc


def _paths(doc, prefix=()):
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list) and doc and not isinstance(doc[0], (int, float)):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@FUZZ
@given(keys=st.sampled_from(_paths(_good_meta())), value=json_values)
def test_meta_json_mutated_fields(keys, value):
    folder = WORK / "meta_fields"
    folder.mkdir(exist_ok=True)
    (folder / META_NAME).write_text(json.dumps(_set_path(_good_meta(), keys, value)))
    (folder / "demo_000.npz").write_bytes(GOOD_NPZ)
    try:
        load_trajectories(folder)
    except UserError as e:
        assert "\n" not in str(e)


@FUZZ
@given(keys=st.sampled_from(_paths(GOOD_CAL)), value=json_values)
def test_calibration_mutated_fields(keys, value):
    path = WORK / "board.json"
    path.write_text(json.dumps(_set_path(json.loads(json.dumps(GOOD_CAL)), keys, value)))
    only_user_errors(calio.load_calibration, path)


tensor_like = st.one_of(
    json_values,
    hnp.arrays(dtype=st.sampled_from([np.float64, np.float32, np.int64]),
               shape=hnp.array_shapes(min_dims=0, max_dims=2, max_side=9)).map(torch.from_numpy))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_model_pt_mutated_fields(good_model, data):
    from robot_app.ds import load_model

    d = torch.load(io.BytesIO(good_model), weights_only=True)
    keys = data.draw(st.sampled_from([(k,) for k in d] + [("state_dict", k) for k in d["state_dict"]]
                                     + [("config", k) for k in d["config"]]))
    _set_path(d, keys, data.draw(tensor_like))
    path = WORK / "mutated.pt"
    buf = io.BytesIO()
    torch.save(d, buf)
    path.write_bytes(buf.getvalue())
    only_user_errors(load_model, path)


def test_named_damage_cases(good_model):
    """The cases of the issue, by name: 0-byte model, NaN weights, NaN pen offset, random bytes as a demo."""
    from robot_app.ds import load_model

    empty = WORK / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(UserError, match="empty.pt: not a readable model file"):
        load_model(empty)
    d = torch.load(io.BytesIO(good_model), weights_only=True)
    name = next(iter(d["state_dict"]))
    d["state_dict"][name] = torch.full_like(d["state_dict"][name], float("nan"))
    torch.save(d, WORK / "nan.pt")
    with pytest.raises(UserError, match=f"nan.pt: 'state_dict.{name}' contains NaN"):
        load_model(WORK / "nan.pt")
    cal = json.loads(json.dumps(GOOD_CAL))
    cal["pen"]["offset_m"] = float("nan")
    (WORK / "nan.json").write_text(json.dumps(cal))
    with pytest.raises(UserError, match="nan.json: pen or fit fields contain NaN"):
        calio.load_calibration(WORK / "nan.json")
    cal["pen"]["offset_m"], cal["board"]["size_m"] = 0.185, [50.0, 0.4]
    (WORK / "big.json").write_text(json.dumps(cal))
    with pytest.raises(UserError, match=r"board.size_m \[50.0, 0.4\] m: each side must be at most"):
        calio.load_calibration(WORK / "big.json")
    noise = WORK / "noise.npz"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(UserError, match="does not start with the zip signature") as e:
        read_demo(noise)
    assert "pickle" not in str(e.value) and "unsafe" not in str(e.value)


# ----- model files: sizes, certificate and digest, behind a digest that matches ----------------
size_like = st.one_of(st.integers(-10**12, 10**12), st.sampled_from([0, 1, 2, 8, 16, 17, 1024, 1025, 8000, 10**5]),
                      st.floats(), st.booleans(), st.none(), st.text(max_size=3))


def _model_paths(d) -> list:
    cert = d["certificate"]
    return ([("config", k) for k in d["config"]] + [("certificate", k) for k in cert]
            + [("certificate", "digest"), ("certificate",), ("units",)])


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_model_pt_resealed_fields(good_model, data):
    """A field changed and the digest recomputed (as a tool that knows the format would write it):
    the bounds and type checks behind the digest hold on their own, before any network is built
    (a width of 10**12 that got past them would exhaust memory here, not fail an assertion)."""
    from robot_app.ds import load_model
    from robot_app.io.models import model_digest

    d = torch.load(io.BytesIO(good_model), weights_only=True)
    keys = data.draw(st.sampled_from(_model_paths(d)))
    _set_path(d, keys, data.draw(size_like | tensor_like))
    if isinstance(d.get("certificate"), dict) and keys != ("certificate", "digest"):
        try:
            d["certificate"]["digest"] = model_digest(d)
        except TypeError:
            pass  # a value the format cannot hold: the reader must refuse it anyway
    path = WORK / "resealed.pt"
    buf = io.BytesIO()
    torch.save(d, buf)
    path.write_bytes(buf.getvalue())
    for check_digest in (True, False):  # `certify` reads without the digest check
        try:
            model = load_model(path, check_digest=check_digest)
        except UserError as e:
            assert "\n" not in str(e) and str(e).startswith(str(path)), str(e)
            continue
        cert = model.certificate
        if check_digest:
            assert cert is None or isinstance(cert.get("passed"), bool)  # never "no", 1 or None as a pass


@FUZZ
@given(digest=st.text(max_size=70) | st.integers() | st.none() | st.floats() | st.lists(st.integers(), max_size=3))
def test_model_pt_any_other_digest_is_refused(good_model, digest):
    from robot_app.ds import load_model

    d = torch.load(io.BytesIO(good_model), weights_only=True)
    if digest == d["certificate"]["digest"]:
        return
    d["certificate"]["digest"] = digest
    path = WORK / "digest.pt"
    torch.save(d, path)
    with pytest.raises(UserError, match="weights changed since certification"):
        load_model(path)
