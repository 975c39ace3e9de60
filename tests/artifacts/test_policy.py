import numpy as np
import pytest

from rossgc_mav.artifacts.certificate import file_sha256
from rossgc_mav.artifacts.policy import (Policy, PolicyError, check_against_certificate, forward, local_jacobian, load_policy,
                               save_policy, zero_output_at_origin)

SIZES = (12, 64, 64, 4)


def _net(seed=0, sizes=SIZES):
    rng = np.random.default_rng(seed)
    W = [rng.uniform(-1, 1, (o, i)) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    b = [rng.uniform(-1, 1, o) / np.sqrt(i) for i, o in zip(sizes[:-1], sizes[1:])]
    return W, zero_output_at_origin(W, b)


def _meta(**kw):
    d = dict(lipschitz_lipsdp=50.0, lipschitz_inf_product=500.0, scale=0.4, certificate_sha256="")
    d.update(kw)
    return d


def _save_raw(path, doc):
    np.savez(path, **doc)
    return path


def _doc(W, b, **kw):
    d = {f"W{i}": w for i, w in enumerate(W)} | {f"b{i}": x for i, x in enumerate(b)}
    return d | _meta(**kw)


def test_round_trip_and_evaluation(tmp_path):
    W, b = _net()
    p = load_policy(save_policy(tmp_path / "a.npz", W, b, **_meta(), trained_steps=123, algo="ppo"))
    assert isinstance(p, Policy) and p.layer_sizes == SIZES
    assert (p.lipschitz_lipsdp, p.scale, p.extra) == (50.0, 0.4, {"trained_steps": 123, "algo": "ppo"})
    rng = np.random.default_rng(1)
    S = rng.normal(size=(7, 12))
    # reference evaluation written out independently of forward()
    ref = np.maximum(np.maximum(S @ W[0].T + b[0], 0) @ W[1].T + b[1], 0) @ W[2].T + b[2]
    assert np.allclose(p(S), ref, rtol=1e-12, atol=1e-12)
    for s, r in zip(S, ref):  # single-state fast path, repeated calls must not leak state
        assert p(s).shape == (4,) and np.allclose(p(s), r, rtol=1e-12, atol=1e-12)
    assert np.abs(p(np.zeros(12))).max() <= 1e-12
    with pytest.raises(ValueError):
        p.weights[0][0, 0] = 1.0  # read-only: the flight service cannot modify a loaded net


def test_zero_output_at_origin_keeps_jacobian():
    rng = np.random.default_rng(2)
    W = [rng.normal(size=(8, 12)), rng.normal(size=(4, 8))]
    b = [rng.normal(size=8), rng.normal(size=4)]
    b0 = zero_output_at_origin(W, b)
    assert np.abs(forward(W, b0, np.zeros(12))).max() < 1e-12
    assert np.abs(forward(W, b, np.zeros(12))).max() > 0.1
    S = rng.normal(size=(5, 12))
    assert np.allclose(local_jacobian(W, b0, S), local_jacobian(W, b, S))
    assert np.array_equal(b0[0], b[0])


def test_local_jacobian_matches_finite_differences():
    W, b = _net(3)
    s = np.random.default_rng(4).normal(size=12)
    eps = 1e-6
    fd = np.stack([(forward(W, b, s + eps * e) - forward(W, b, s - eps * e)) / (2 * eps) for e in np.eye(12)], 1)
    assert np.allclose(local_jacobian(W, b, s), fd, atol=1e-6)


@pytest.mark.parametrize("mutate,message", [
    (lambda d: d.update(W1=np.zeros((64, 63))), r"W1 has shape \(64, 63\), expected \(64, 64\)"),
    (lambda d: d.update(W0=np.zeros((64, 11))), r"W0 has shape \(64, 11\), expected \(64, 12\)"),
    (lambda d: d.update(b2=np.zeros(3)), r"b2 has shape \(3,\), expected \(4,\)"),
    (lambda d: d.update(W1=np.zeros(64)), r"W1 has shape \(64,\), expected \(n >= 1, 64\)"),
    (lambda d: d.pop("b1"), "missing key b1"),
    (lambda d: (d.pop("W1"), d.pop("b1")), "layer keys are not contiguous, missing W1"),
    (lambda d: d.pop("scale"), "missing metadata key scale"),
    (lambda d: d.update(lipschitz_lipsdp=np.nan), "lipschitz_lipsdp must be a finite number"),
    (lambda d: d.update(scale=0.0), "scale must be > 0"),
    (lambda d: d.update(certificate_sha256="abc"), "certificate_sha256 must be 64"),
    (lambda d: d["W1"].__setitem__((3, 3), np.inf), "W1 holds NaN or inf"),
    (lambda d: d.update(b2=d["b2"] + 1e-6), r"pi\(0\) = .* must be 0"),
    (lambda d: d.update(lipschitz_lipsdp=1e-3), "lipschitz_lipsdp = .* is below the local gain"),
    (lambda d: d.update(W2=d["W2"] * 1e4, b2=d["b2"] * 1e4), "lipschitz_lipsdp = .* is below the local gain"),  # weights edited later
])
def test_bad_file_names_file_and_key(tmp_path, mutate, message):
    W, b = _net()
    doc = _doc([w.copy() for w in W], [x.copy() for x in b])
    mutate(doc)
    path = _save_raw(tmp_path / "x.npz", doc)
    with pytest.raises(PolicyError, match=f"x.npz: {message}"):
        load_policy(path)


def test_unreadable_files(tmp_path):
    with pytest.raises(PolicyError, match="nope.npz: cannot read"):
        load_policy(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PolicyError, match="junk.npz: not a valid policy"):
        load_policy(tmp_path / "junk.npz")
    np.savez(tmp_path / "obj.npz", W0=np.array([object()], dtype=object))
    with pytest.raises(PolicyError, match="obj.npz"):
        load_policy(tmp_path / "obj.npz")


def test_save_refuses_invalid(tmp_path):
    W, b = _net()
    with pytest.raises(PolicyError, match=r"pi\(0\)"):
        save_policy(tmp_path / "a.npz", W, [b[0], b[1], b[2] + 1.0], **_meta())
    with pytest.raises(PolicyError, match="reserved key"):
        save_policy(tmp_path / "a.npz", W, b, **_meta(), W7=1.0)
    assert not (tmp_path / "a.npz").exists()


def _any_certificate(tmp_path):
    """(path, sha256) of a file check_against_certificate can name (it reads only the bytes' hash)."""
    cert = tmp_path / "c.json"
    cert.write_text('{"any": "bytes"}\n')
    return cert, file_sha256(cert)


def test_check_against_certificate(tmp_path):
    cert, sha = _any_certificate(tmp_path)
    W, b = _net()
    p = load_policy(save_policy(tmp_path / "a.npz", W, b, **_meta(certificate_sha256=sha)))
    check_against_certificate(p, cert, L_cert=50.0)
    check_against_certificate(p, sha, L_cert=60.0)
    with pytest.raises(PolicyError, match="exceeds the certified bound"):
        check_against_certificate(p, cert, L_cert=49.9)
    cert.write_text('{"any": "other bytes"}\n')
    with pytest.raises(PolicyError, match="does not match"):
        check_against_certificate(p, cert, L_cert=50.0)
    with pytest.raises(PolicyError, match="cannot read certificate"):
        check_against_certificate(p, tmp_path / "missing.json", L_cert=50.0)
    with pytest.raises(PolicyError, match="does not match"):
        check_against_certificate(p, "0" * 64, L_cert=50.0)


def test_linear_policy_and_state_shape(tmp_path):
    W = np.random.default_rng(5).normal(size=(4, 12))
    p = load_policy(save_policy(tmp_path / "lin.npz", [W], [np.zeros(4)], **_meta(lipschitz_lipsdp=1e3)))
    s = np.arange(12.0)
    assert p.layer_sizes == (12, 4) and np.allclose(p(s), W @ s)
    with pytest.raises(PolicyError, match=r"lin.npz: state must have shape \(..., 12\)"):
        p(np.zeros(11))
