"""Mutated scenes through the user's path: ``python -m pdem run SCENE --steps 1`` (in-process
``pdem.app.cli.main``: scene loading, Simulation construction, time-step checks, the start-up impact
check, one step) must end with exit 0, 2 (bad input, a message naming the key) or 3 (unstable),
never with a traceback or an internal error (exit 1).

The base is the embedded sandpile scene. A mutation replaces one number by a value of the wrong
type, a negative, zero, a huge or a non-finite number; deletes or truncates a line; adds a stray
key; or empties an array.
"""
from __future__ import annotations

import re
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pdem.app import cli
from pdem.scene import embedded_scene_text

BASE = embedded_scene_text("sandpile").splitlines()
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")


def _number_sites():
    """(line, start, end) of every number to the right of an '=' outside comments."""
    sites = []
    for i, line in enumerate(BASE):
        code = line.split("#")[0]
        if "=" not in code:
            continue
        eq = code.index("=")
        sites += [(i, m.start(), m.end()) for m in NUMBER.finditer(code) if m.start() > eq]
    return sites


SITES = _number_sites()
ARRAYS = [i for i, line in enumerate(BASE) if re.search(r"=\s*\[", line.split("#")[0])]
VALUE_LINES = [i for i, line in enumerate(BASE) if "=" in line.split("#")[0]]

EXTREMES = ["0", "-0.0", "-1", "1e308", "-1e308", "1e-308", "5e-324", "inf", "-inf", "nan",
            "123456789012345678901234567890", "-9223372036854775808", '"x"', "true", "[]",
            "{}", "[1.0, 2.0]"]
values = st.one_of(st.sampled_from(EXTREMES),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr).map(
                       lambda s: {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(s, s)),
                   st.integers().map(str))
mutations = st.one_of(
    st.tuples(st.just("value"), st.integers(0, len(SITES) - 1), values),
    st.tuples(st.just("delete"), st.sampled_from(VALUE_LINES), st.just("")),
    st.tuples(st.just("truncate"), st.sampled_from(VALUE_LINES), st.integers(1, 40).map(str)),
    st.tuples(st.just("stray"), st.sampled_from(VALUE_LINES), st.just("stray_key = 1")),
    st.tuples(st.just("empty"), st.sampled_from(ARRAYS), st.just("[]")),
)


def mutate(kind: str, where: int, value: str) -> str:
    lines = list(BASE)
    if kind == "value":
        i, a, b = SITES[where]
        lines[i] = lines[i][:a] + value + lines[i][b:]
    elif kind == "delete":
        del lines[where]
    elif kind == "truncate":
        lines[where] = lines[where][:int(value)]
    elif kind == "stray":
        lines.insert(where + 1, value)
    elif kind == "empty":
        code = lines[where].split("#")[0]
        lines[where] = code[:code.index("=") + 1] + " " + value
    return "\n".join(lines) + "\n"


def _site(line_text: str) -> int:
    """Index in SITES of the first number on the line that starts with ``line_text``."""
    return next(k for k, (i, _, _) in enumerate(SITES) if BASE[i].startswith(line_text))


# capsys: readouterr() empties it after every example
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                        HealthCheck.function_scoped_fixture])
@given(mutation=mutations)
# the two found by mutating the sandpile value by value (were ZeroDivisionError, OverflowError)
@example(mutation=("value", _site("stiffness_reduction"), "1e308"))
@example(mutation=("value", _site("interval = 0.05"), "1e308"))
@example(mutation=("value", _site("dt = 5e-6"), "1e-308"))
@example(mutation=("value", _site("rate = 2000.0"), "1e-308"))   # was OverflowError
def test_mutated_scene_never_ends_in_an_internal_error(mutation, capsys):
    text = mutate(*mutation)
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "mutated.toml"
        scene.write_text(text)
        rc = cli.main(["run", str(scene), "--steps", "1", "--no-frames",
                       "--out", str(Path(tmp) / "out")])
    out = capsys.readouterr()
    everything = out.out + out.err
    assert rc in (0, 2, 3), (mutation, rc, out.err[-2000:])
    assert "Traceback" not in everything, (mutation, everything[-2000:])
    if rc == 2:
        assert "mutated.toml" in out.err or "dt =" in out.err, (mutation, out.err)


def test_the_known_crashes_now_name_the_key(tmp_path, capsys):
    """stiffness_reduction = 1e308 and [output] interval = 1e308: exit 2 with key and range."""
    for line, key, bound in [("stiffness_reduction", "contact.stiffness_reduction",
                              "must be in [1, 1e+06]"),
                             ("interval = 0.05", "output.interval", "must be in (0, 1e+06] [s]")]:
        scene = tmp_path / "s.toml"
        scene.write_text(mutate("value", _site(line), "1e308"))
        rc = cli.main(["run", str(scene), "--steps", "1", "--no-frames", "--out",
                       str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert f"{scene}: {key} = 1e+308: {bound}" in err, err


@pytest.mark.parametrize("dt,code", [("1e-9", 2), ("5e-6", 0)])
def test_dt_far_below_the_rayleigh_time_is_refused(tmp_path, capsys, dt, code):
    """t_Rayleigh = 5.24e-6 s here: 1e-9 s is 2e-4 t_R (each impact would take ~20 000 steps)."""
    scene = tmp_path / "s.toml"
    scene.write_text(mutate("value", _site("dt = 5e-6"), dt))
    rc = cli.main(["run", str(scene), "--steps", "1", "--no-frames", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == code, err
    if code == 2:
        assert "below the smallest supported 0.001 x t_Rayleigh" in err, err
