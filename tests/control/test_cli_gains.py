"""``softnash gains``: the JSON document agrees with an independent recomputation of the closed form."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import yaml
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[2]
OMEGA6 = ROOT / "protocols" / "softnash-omega6.yaml"
runner = CliRunner()


def gains_json(path: Path) -> dict:
    result = runner.invoke(app, ["gains", str(path), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def doc() -> dict:
    return gains_json(OMEGA6)


@pytest.fixture(scope="module")
def protocol():
    return load_protocol(OMEGA6).protocol


def arr(doc, key):
    return np.asarray(doc[key], dtype=float)


def test_json_has_the_documented_fields(doc, protocol):
    for key in ("dt", "mass", "damping", "A", "B", "Q", "R", "S", "alpha", "P", "modes"):
        assert key in doc, key
    assert arr(doc, "A").shape == (6, 6) and arr(doc, "B").shape == (6, 3) and arr(doc, "P").shape == (6, 6)
    assert doc["dt"] == pytest.approx(1.0 / protocol.trial.sample_rate_hz)
    assert [m["name"] for m in doc["modes"]] == protocol.mode_names
    for m in doc["modes"]:
        assert set(m) >= {"name", "kind", "tau", "K", "alpha_tau", "spectral_radius", "stable"}
        assert np.asarray(m["K"]).shape == (3, 6) and np.asarray(m["alpha_tau"]).shape == (3, 3)
        assert isinstance(m["stable"], bool)
    assert doc["protocol_sha256"] == load_protocol(OMEGA6).sha256


def test_A_B_are_the_exact_zoh_of_the_json_mass_and_damping(doc):
    m, b, dt = np.asarray(doc["mass"]), np.asarray(doc["damping"]), doc["dt"]
    Ac = np.zeros((6, 6))
    Ac[:3, 3:] = np.eye(3)
    Ac[3:, 3:] = -np.diag(b / m)
    Bc = np.vstack([np.zeros((3, 3)), np.diag(1 / m)])
    # series of the augmented exponential: sum_k (M dt)^k / k!  (||M dt|| << 1 at the servo period)
    M = np.zeros((9, 9))
    M[:6, :6], M[:6, 6:] = Ac, Bc
    E, term = np.eye(9), np.eye(9)
    for k in range(1, 30):
        term = term @ (M * dt) / k
        E = E + term
    np.testing.assert_allclose(arr(doc, "A"), E[:6, :6], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(arr(doc, "B"), E[:6, 6:], rtol=1e-10, atol=1e-18)


def test_P_solves_the_dare_of_the_json_weights(doc):
    A, B, Q, R, P = (arr(doc, k) for k in ("A", "B", "Q", "R", "P"))
    BtPA = B.T @ P @ A
    residual = Q + A.T @ P @ A - BtPA.T @ np.linalg.solve(R + B.T @ P @ B, BtPA) - P
    assert np.linalg.norm(residual) / np.linalg.norm(P) < 1e-10
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-9)


def test_every_softnash_mode_is_the_closed_form_of_the_json(doc):
    """K = H^-1 B'PA, alpha_tau = H^-1 tau S alpha, H = R + tau S + B'PB from the JSON's own matrices."""
    A, B, P, R, S, alpha = (arr(doc, k) for k in ("A", "B", "P", "R", "S", "alpha"))
    softnash = [m for m in doc["modes"] if m["kind"] == "softnash"]
    assert len(softnash) == 6
    for m in softnash:
        tau = m["tau"]
        H = R + tau * S + B.T @ P @ B
        K = np.linalg.inv(H) @ B.T @ P @ A
        a = np.linalg.inv(H) @ (tau * S @ alpha)
        np.testing.assert_allclose(m["K"], K, rtol=1e-9, atol=1e-9 * np.abs(K).max(), err_msg=m["name"])
        np.testing.assert_allclose(m["alpha_tau"], a, rtol=1e-9, atol=1e-12, err_msg=m["name"])
        assert m["name"] == f"NASH_{tau:g}"


def test_classic_is_its_pd_gains_and_none_is_zero(doc):
    raw = yaml.safe_load(OMEGA6.read_text())["controller"]["classic"]
    kp, kd = float(raw["stiffness_N_per_m"]), float(raw["damping_Ns_per_m"])
    modes = {m["name"]: m for m in doc["modes"]}
    assert modes["CLASSIC"]["tau"] is None and modes["NONE"]["tau"] is None
    np.testing.assert_array_equal(modes["CLASSIC"]["K"], np.hstack([kp * np.eye(3), kd * np.eye(3)]))
    np.testing.assert_array_equal(modes["CLASSIC"]["alpha_tau"], np.zeros((3, 3)))
    np.testing.assert_array_equal(modes["NONE"]["K"], np.zeros((3, 6)))
    np.testing.assert_array_equal(modes["NONE"]["alpha_tau"], np.zeros((3, 3)))


def test_spectral_radius_and_stable_from_the_json(doc):
    A, B = arr(doc, "A"), arr(doc, "B")
    E_v = np.hstack([np.zeros((3, 3)), np.eye(3)])
    for m in doc["modes"]:
        K, a, k_uh = np.asarray(m["K"]), np.asarray(m["alpha_tau"]), m["human_command_gain_Ns_per_m"]
        rho = np.abs(np.linalg.eigvals(A - B @ K + B @ a @ (k_uh * E_v))).max()
        assert m["spectral_radius"] == pytest.approx(rho, rel=1e-12), m["name"]
        assert m["stable"] is bool(rho <= 1 + 1e-12 and m["spectral_radius_with_human"] < 1)
        assert m["stable"], m["name"]


def test_inflated_reading_in_the_json(tmp_path):
    text = OMEGA6.read_text().replace("value_function: literal", "value_function: inflated")
    assert "value_function: inflated" in text
    path = tmp_path / "inflated.yaml"
    path.write_text(text)
    doc = gains_json(path)
    assert doc["value_function"] == "inflated"
    A, B, Q, R, S = (arr(doc, k) for k in ("A", "B", "Q", "R", "S"))
    for m in doc["modes"]:
        if m["kind"] != "softnash":
            continue
        Rt = R + m["tau"] * S
        P = scipy.linalg.solve_discrete_are(A, B, Q, Rt)
        np.testing.assert_allclose(m["K"], np.linalg.solve(Rt + B.T @ P @ B, B.T @ P @ A), rtol=1e-8, atol=1e-9)


def test_table_lists_every_mode(protocol):
    result = runner.invoke(app, ["gains", str(OMEGA6)])
    assert result.exit_code == 0, result.output
    for name in protocol.mode_names:
        assert name in result.stdout
    assert "literal" in result.stdout
    assert result.stderr == ""


def test_warnings_go_to_stderr_and_the_json_stays_clean(tmp_path):
    text = OMEGA6.read_text().replace("human_command_gain_Ns_per_m: 1.5", "human_command_gain_Ns_per_m: 50")
    assert "human_command_gain_Ns_per_m: 50" in text
    path = tmp_path / "hot.yaml"
    path.write_text(text)
    result = runner.invoke(app, ["gains", str(path), "--json"])
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    nash8 = next(m for m in doc["modes"] if m["name"] == "NASH_8")
    assert nash8["stable"] is False and nash8["warnings"]
    lines = result.stderr.splitlines()
    assert lines and all(line.startswith("Warning: ") for line in lines)
    assert any("NASH_8" in line and "exceeds the modelled damping" in line for line in lines)
    assert any("NASH_8" in line and "unstable" in line for line in lines)


@pytest.mark.parametrize("text, start", [("modes:\n", "(root): required fields are missing"),
                                         ("", "empty protocol file")])
def test_bad_protocol_is_one_line_exit_2(tmp_path, text, start):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = runner.invoke(app, ["gains", str(path), "--json"])
    assert result.exit_code == 2
    assert result.stdout == ""
    assert result.stderr.startswith("Error: ") and result.stderr.count("\n") == 1
    assert start in result.stderr and "Traceback" not in result.stderr


def test_missing_protocol_file(tmp_path):
    result = runner.invoke(app, ["gains", str(tmp_path / "nope.yaml")])
    assert result.exit_code == 2
    assert result.stderr == f"Error: {tmp_path / 'nope.yaml'}: no such protocol file\n"
