"""YAML configuration: defaults, validation by introspection, errors that name the key."""

from __future__ import annotations

import shutil
import typing
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

import pytest

from canest.config import (
    DEFAULT_DT,
    ESTIMATOR_NAMES,
    Config,
    default_config_path,
    load_config,
    parse_config,
)
from canest.core.params import Params
from canest.errors import CanestError, ConfigError
from canest.frames import default_dbc_path
from canest.frames.mapping import InputSpecs

DBC = Path(__file__).resolve().parents[2] / "dbc" / "canest.dbc"


def write(tmp_path: Path, text: str, name: str = "canest.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def error_of(tmp_path: Path, text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, text))
    return info.value


def test_packaged_defaults_load() -> None:
    c = load_config()
    assert c.source == default_config_path()
    assert c.estimator.name == "ekf" and c.estimator.dt == DEFAULT_DT == c.params.dt
    assert c.dbc.path.samefile(DBC) and c.dbc.vehicle == c.dbc.path
    assert c.inputs == InputSpecs()
    assert c.outputs.state == "CANEST_STATE" and c.state.path is None
    assert c.params == Params(dt=DEFAULT_DT)


def test_the_default_file_says_what_the_code_defaults_are(tmp_path: Path) -> None:
    empty = load_config(write(tmp_path, ""))
    assert replace(empty, source=None) == replace(load_config(), source=None)
    assert replace(empty, source=None) == Config()


def test_the_brief_example_error_message(tmp_path: Path) -> None:
    err = error_of(
        tmp_path, "inputs:\n  yaw_rate: {message: IMU_YAW_RATE, signal: YAW_RATE, unit: degs}\n"
    )
    assert err.key == "inputs.yaw_rate.unit"
    assert "config key 'inputs.yaw_rate.unit': expected one of deg/s, rad/s, got 'degs'" in str(err)
    assert str(err).startswith(str(tmp_path))  # the file is named too
    assert isinstance(err, CanestError)


@pytest.mark.parametrize(
    ("text", "key", "hint"),
    [
        ("estimatr: {name: ekf}\n", "estimatr", "did you mean 'estimator'"),
        ("estimator: {nmae: ekf}\n", "estimator.nmae", "did you mean 'name'"),
        ("ekf: {q_brr: 1.0}\n", "ekf.q_brr", "did you mean 'q_br'"),
        ("vehicle: {mass: 1200}\n", "vehicle.mass", "expected one of m, iz"),
        ("inputs: {yaw: {}}\n", "inputs.yaw", "did you mean 'yaw_rate'"),
        ("timeouts: {steering: 0.1}\n", "timeouts.steering", "did you mean 'steer'"),
    ],
)
def test_an_unknown_key_is_named_with_a_suggestion(
    tmp_path: Path, text: str, key: str, hint: str
) -> None:
    err = error_of(tmp_path, text)
    assert err.key == key and "unknown key" in str(err) and hint in str(err)


@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        ("vehicle: {m: heavy}\n", "vehicle.m", "expected a finite number, got 'heavy'"),
        ("vehicle: {m: .inf}\n", "vehicle.m", "expected a finite number, got inf"),
        ("guards: {vx_min: .nan}\n", "guards.vx_min", "expected a finite number"),
        ("guards: {vx_min: true}\n", "guards.vx_min", "expected a finite number, got True"),
        ("paper: {fix_units: 1}\n", "paper.fix_units", "expected true or false, got 1"),
        ("paper: {sigma_per: minute}\n", "paper.sigma_per", "expected one of second, step"),
        ("estimator: {name: kalman}\n", "estimator.name", "expected one of paper, paper-li"),
        ("estimator: {dt: 0}\n", "estimator.dt", "expected a step from 0.0005 to 0.1 s, got 0.0"),
        ("bus: {bitrate: fast}\n", "bus.bitrate", "expected an integer, got 'fast'"),
        ("dbc: {path: nowhere.dbc}\n", "dbc.path", "expected an existing file"),
        ("dbc: {vehicle: nowhere.dbc}\n", "dbc.vehicle", "expected an existing file"),
        ("ekf: [1, 2]\n", "ekf", "expected a section to be a mapping"),
        ("inputs: {vx: {message: M, unit: m/s}}\n", "inputs.vx.signal", "missing"),
        ("inputs: {vx: {message: M, signal: [], unit: m/s}}\n", "inputs.vx.signal", "non-empty"),
        (
            "inputs: {vx: {message: M, signal: S, unit: m/s, sign: 2}}\n",
            "inputs.vx.sign",
            "expected 1 or -1",
        ),
        (
            "inputs: {vx: {message: M, signal: S, unit: m/s, steering_ratio: 2}}\n",
            "inputs.vx.steering_ratio",
            "unknown key",
        ),
        (
            "inputs: {steer: {message: M, signal: S, unit: deg, steering_ratio: -3}}\n",
            "inputs.steer.steering_ratio",
            "expected a ratio from 1 to 40, got -3.0",
        ),
        (
            "inputs: {ay: {message: M, signal: S, unit: m/s2, combine: max}}\n",
            "inputs.ay.combine",
            "expected one of sum, mean",
        ),
        ("timeouts: {vx: -1}\n", "timeouts.vx", "expected a timeout > 0 s"),
        ("state: {interval: 0}\n", "state.interval", "expected an interval > 0 s"),
    ],
)
def test_a_wrong_value_names_its_key_and_says_expected_vs_got(
    tmp_path: Path, text: str, key: str, expected: str
) -> None:
    err = error_of(tmp_path, text)
    assert err.key == key
    assert expected in str(err), str(err)


def test_the_top_level_must_be_a_mapping_and_yaml_must_parse(tmp_path: Path) -> None:
    assert "mapping" in str(error_of(tmp_path, "- a\n- b\n"))
    assert "expected valid YAML" in str(error_of(tmp_path, "bus: {interface: [\n"))
    with pytest.raises(ConfigError, match="expected a readable YAML file"):
        load_config(tmp_path / "missing.yaml")


def test_every_params_field_is_configurable_by_introspection() -> None:
    """Each field of each section dataclass, set in YAML, lands in Params (none hard-coded)."""
    hints = typing.get_type_hints(Params)
    data: dict[str, dict[str, object]] = {}
    expected: dict[str, dict[str, object]] = {}
    for f in fields(Params):
        cls = hints[f.name]
        if not (isinstance(cls, type) and is_dataclass(cls)):
            continue
        section_hints = typing.get_type_hints(cls)
        default = cls()
        for sf in fields(cls):
            tp, old = section_hints[sf.name], getattr(default, sf.name)
            if typing.get_origin(tp) is typing.Literal:
                new: object = next(a for a in typing.get_args(tp) if a != old)
            elif tp is bool:
                new = not old
            elif tp is int:
                new = old + 1
            else:
                new = float(old) * 1.5 + 0.25
            data.setdefault(f.name, {})[sf.name] = new
            expected.setdefault(f.name, {})[sf.name] = new
    c = parse_config(data)
    for section, values in expected.items():
        for name, value in values.items():
            assert getattr(getattr(c.params, section), name) == value, f"{section}.{name}"


def test_yaml_1_1_exponents_without_a_dot_are_numbers(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, "ekf: {q_br: 1e-4, q_bay: 2.5e-6}\n"))
    assert c.params.ekf.q_br == 1e-4 and c.params.ekf.q_bay == 2.5e-6


def test_relative_paths_resolve_against_the_yaml_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg_dir = tmp_path / "cfg"
    cfg_dir.mkdir()
    shutil.copy(DBC, cfg_dir / "car.dbc")
    p = write(cfg_dir, "dbc: {vehicle: car.dbc}\nstate: {path: learned.json}\n")
    monkeypatch.chdir(tmp_path)  # not the YAML's folder
    c = load_config(p)
    assert c.dbc.vehicle == cfg_dir / "car.dbc"
    assert c.dbc.path == default_dbc_path()
    assert c.state.path == cfg_dir / "learned.json"


def test_a_partial_inputs_section_keeps_the_other_defaults_and_the_vehicle_ratio(
    tmp_path: Path,
) -> None:
    c = load_config(
        write(
            tmp_path,
            "vehicle: {steering_ratio: 14.5}\n"
            "inputs:\n"
            "  vx: {message: WHEELS, signal: [FL, FR], unit: km/h, combine: mean, sign: -1}\n",
        )
    )
    assert c.inputs.vx.signals == ("FL", "FR") and c.inputs.vx.sign == -1.0
    assert c.inputs.vx.combine == "mean" and c.inputs.vx.invalid_signal is None
    assert c.inputs.yaw_rate == InputSpecs().yaw_rate
    assert c.inputs.steer.steering_ratio == 14.5  # defaults to vehicle.steering_ratio
    c = load_config(
        write(tmp_path, "inputs:\n  steer: {message: S, signal: A, unit: rad, steering_ratio: 1}\n")
    )
    assert c.inputs.steer.steering_ratio == 1.0 and c.inputs.steer.unit == "rad"


def test_bus_and_estimator_sections(tmp_path: Path) -> None:
    c = load_config(
        write(
            tmp_path,
            "bus: {interface: socketcan, channel: vcan0, bitrate: 500000}\n"
            "estimator: {name: paper-literal, dt: 0.001}\n"
            "timeouts: {yaw_rate: 0.03}\n",
        )
    )
    assert (c.bus.interface, c.bus.channel, c.bus.bitrate) == ("socketcan", "vcan0", 500000)
    assert c.estimator.name == "paper-literal" and c.params.dt == 0.001
    assert c.timeouts.as_tuple() == (0.03, None, None, None)


def test_every_configurable_estimator_exists_in_the_core() -> None:
    from canest.core.estimator import DEFAULT_ESTIMATOR as CORE_DEFAULT
    from canest.core.estimator import estimator_names

    assert set(ESTIMATOR_NAMES) <= set(estimator_names())
    assert load_config().estimator.name == CORE_DEFAULT


# --- checks: the service's input plausibility checks ------------------------------------------


def test_the_checks_default_to_the_input_checks_of_the_code(tmp_path: Path) -> None:
    from canest.config import InputChecks

    today = InputChecks(  # the values InputChecks() had before the section existed
        jump=(1.0, 15.0, 3.0, 0.1),
        spike_accept=3,
        stuck_s=(0.5, 0.5, float("inf"), 1.0),
        stuck_ref=(1, 0, -1, 0),
        stuck_move=(0.5, 0.05, float("inf"), 0.05),
        stuck_ref_tau=0.1,
        fault_hold_s=0.5,
        recover_s=0.5,
        reset_hold_s=0.3,
    )
    assert InputChecks() == today
    assert load_config().checks == today  # the packaged default.yaml spells every value out
    assert load_config(write(tmp_path, "")).checks == today
    assert load_config(write(tmp_path, "checks: {}\n")).checks == today


def test_a_partial_checks_section_keeps_the_other_defaults(tmp_path: Path) -> None:
    c = load_config(
        write(
            tmp_path,
            "checks:\n"
            "  jump: {ay: 2.5, steer: null}\n"
            "  stuck_s: {yaw_rate: 1.5, vx: 2.0}\n"
            "  stuck_ref: {vx: ay}\n"
            "  stuck_move: {vx: 0.3}\n"
            "  spike_accept: 5\n"
            "  fault_hold_s: 0\n"
            "  stuck_ref_tau: 1e-1\n",
        )
    ).checks
    inf = float("inf")
    assert c.jump == (1.0, 2.5, 3.0, inf)  # null: no spike check on the steering
    assert c.stuck_s == (1.5, 0.5, 2.0, 1.0)
    assert c.stuck_ref == (1, 0, 1, 0) and c.stuck_move == (0.5, 0.05, 0.3, 0.05)
    assert c.spike_accept == 5 and c.fault_hold_s == 0.0 and c.stuck_ref_tau == 0.1
    assert c.recover_s == 0.5 and c.reset_hold_s == 0.3


@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        ("checks: {jmp: {ay: 1}}\n", "checks.jmp", "unknown key (did you mean 'jump'?)"),
        (
            "checks: {jump: {delta: 1}}\n",
            "checks.jump.delta",
            "expected one of yaw_rate, ay, vx, steer",
        ),
        ("checks: {stuck_s: {yaw: 1}}\n", "checks.stuck_s.yaw", "did you mean 'yaw_rate'"),
        ("checks: {jump: 1.0}\n", "checks.jump", "expected a mapping of yaw_rate, ay, vx, steer"),
        ("checks: {jump: {ay: -1}}\n", "checks.jump.ay", "expected a change per 10 ms > 0"),
        ("checks: {jump: {ay: 0}}\n", "checks.jump.ay", "expected a change per 10 ms > 0"),
        ("checks: {jump: {ay: big}}\n", "checks.jump.ay", "expected a finite number, got 'big'"),
        ("checks: {jump: {ay: .inf}}\n", "checks.jump.ay", "expected a finite number"),
        ("checks: {stuck_s: {ay: -0.5}}\n", "checks.stuck_s.ay", "expected a time > 0 s"),
        ("checks: {stuck_move: {ay: -0.1}}\n", "checks.stuck_move.ay", "expected a range >= 0"),
        (
            "checks: {stuck_move: {ay: true}}\n",
            "checks.stuck_move.ay",
            "expected a finite number, got True",
        ),
        (
            "checks: {stuck_ref: {ay: ay}}\n",
            "checks.stuck_ref.ay",
            "expected one of yaw_rate, vx, steer, got 'ay'",
        ),
        ("checks: {stuck_ref: {ay: yawrate}}\n", "checks.stuck_ref.ay", "did you mean 'yaw_rate'"),
        (
            "checks: {stuck_ref: {ay: null}}\n",
            "checks.stuck_ref.ay",
            "expected the input that must move while ay is unchanged (or set checks.stuck_s.ay: "
            "null to turn the check off), got none",
        ),
        ("checks: {stuck_s: {vx: 1.0}}\n", "checks.stuck_ref.vx", "expected the input"),
        (
            "checks: {stuck_s: {vx: 1.0}, stuck_ref: {vx: ay}}\n",
            "checks.stuck_move.vx",
            "expected how far ay must move while vx is unchanged",
        ),
        ("checks: {spike_accept: 0}\n", "checks.spike_accept", "expected a count >= 1, got 0"),
        ("checks: {spike_accept: 2.5}\n", "checks.spike_accept", "expected an integer"),
        ("checks: {stuck_ref_tau: 0}\n", "checks.stuck_ref_tau", "expected a time constant > 0"),
        ("checks: {fault_hold_s: -1}\n", "checks.fault_hold_s", "expected a time >= 0 s"),
        ("checks: {recover_s: soon}\n", "checks.recover_s", "expected a finite number"),
        ("checks: [1, 2]\n", "checks", "expected a section to be a mapping"),
    ],
)
def test_a_wrong_check_names_its_key_and_says_expected_vs_got(
    tmp_path: Path, text: str, key: str, expected: str
) -> None:
    err = error_of(tmp_path, text)
    assert err.key == key
    assert expected in str(err), str(err)


def test_stuck_checks_can_be_turned_off(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, "checks: {stuck_s: {ay: null}, stuck_ref: {ay: null}}\n"))
    assert c.checks.stuck_s[1] == float("inf") and c.checks.stuck_ref[1] == -1


# --- hostile and mistaken input (issue 12) -------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        # item 4: a step an ECU can have (2 kHz to 10 Hz), not one that runs forever
        ("estimator: {dt: 1.0e-9}\n", "estimator.dt", "from 0.0005 to 0.1 s, got 1e-09"),
        ("estimator: {dt: 1.0e-7}\n", "estimator.dt", "from 0.0005 to 0.1 s, got 1e-07"),
        ("estimator: {dt: 5}\n", "estimator.dt", "from 0.0005 to 0.1 s, got 5.0"),
        # item 8: vehicle parameters a vehicle can have (no division by zero downstream)
        ("vehicle: {m: 0}\n", "vehicle.m", "from 100 to 60000 kg, got 0.0"),
        ("vehicle: {m: -1270}\n", "vehicle.m", "from 100 to 60000 kg, got -1270.0"),
        ("vehicle: {m: 1.0e+308}\n", "vehicle.m", "from 100 to 60000 kg, got 1e+308"),
        ("nominal: {iz0: 0}\n", "nominal.iz0", "kg·m², got 0.0"),
        ("nominal: {m0: 0}\n", "nominal.m0", "from 100 to 60000 kg"),
        ("vehicle: {iz: -1}\n", "vehicle.iz", "kg·m², got -1.0"),
        ("vehicle: {lf: -1.0}\n", "vehicle.lf", "from 0.05 to 10 m, got -1.0"),
        ("vehicle: {lf: 0, lr: 0}\n", "vehicle.lf", "from 0.05 to 10 m, got 0.0"),
        ("vehicle: {lr: 0}\n", "vehicle.lr", "from 0.05 to 10 m, got 0.0"),
        ("vehicle: {steering_ratio: 0}\n", "vehicle.steering_ratio", "from 1 to 40, got 0.0"),
        (
            "inputs: {steer: {steering_ratio: 0}}\n",
            "inputs.steer.steering_ratio",
            "from 1 to 40, got 0.0",
        ),
    ],
)
def test_physical_parameters_outside_their_range_are_refused(
    tmp_path: Path, text: str, key: str, expected: str
) -> None:
    """Items 4 and 8: GIVEN a step or a vehicle parameter no real vehicle or ECU has, THEN a
    ConfigError naming the key and the range (canest.core.params.LIMITS), not a hang, a
    ZeroDivisionError or a silently absurd model."""
    err = error_of(tmp_path, text)
    assert err.key == key and expected in str(err), str(err)


def test_the_range_edges_are_accepted(tmp_path: Path) -> None:
    from canest.core.params import LIMITS

    lo = {k: v[0] for k, v in LIMITS.items()}
    hi = {k: v[1] for k, v in LIMITS.items()}
    for edge in (lo, hi):
        sections: dict[str, dict[str, float]] = {}
        for key, v in edge.items():
            section, _, name = key.partition(".")
            sections.setdefault(section, {})[name] = v
        text = "".join(
            f"{s}: {{{', '.join(f'{n}: {v!r}' for n, v in d.items())}}}\n"
            for s, d in sections.items()
        )
        c = load_config(write(tmp_path, text))
        assert c.estimator.dt == edge["estimator.dt"] and c.params.vehicle.m == edge["vehicle.m"]


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        # (nested 2,000 deep, ~1.5 s of parsing: tests/scenario/test_config_nested.py)
        # a 5,000-digit integer: named by its key, not "Exceeds the limit (4300 digits)"
        (
            b"vehicle: {m: " + b"9" * 5000 + b"}\n",
            "config key 'vehicle.m': expected a finite number, got an integer of 5000 digits",
        ),
        (b"vehicle: {m: " + b"9" * 400 + b"}\n", "config key 'vehicle.m': expected a finite"),
        # not UTF-8: the file is named
        (b"vehicle: {m: 1200}\n# \xff\xfe\n", "expected UTF-8 text, got the byte 0xff"),
    ],
)
def test_hostile_yaml_is_a_one_line_error_naming_the_file(
    tmp_path: Path, content: bytes, expected: str
) -> None:
    p = tmp_path / "hostile.yaml"
    p.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    text = str(info.value)
    assert text.startswith(str(p)) and expected in text and "\n" not in text, text
    assert len(text) < 300


@pytest.mark.parametrize(
    "content",
    [
        "root:$6$Gq.secret.hash:19000:0:99999:7:::\ndaemon:*:19000:0:99999:7:::\n",
        "root:x:0:0:root:/root:/bin/bash\n  nobody: [\n",
        "secret-token-1234\n",
    ],
)
def test_a_mistaken_config_path_is_never_quoted(tmp_path: Path, content: str) -> None:
    """Item 10: GIVEN --config naming a file that is no configuration (a password file), THEN
    the error says what was expected and where, without quoting the file."""
    p = write(tmp_path, content, "shadow")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    text = str(info.value)
    said = text.removeprefix(str(p))  # (the path itself has root in it: /tmp/pytest-of-root)
    assert "secret" not in said and "root" not in said and "nobody" not in said, text
    assert "expected" in said and "\n" not in text


def test_one_field_of_an_input_is_merged_onto_the_default_input(tmp_path: Path) -> None:
    """Item 20: GIVEN `inputs: {yaw_rate: {unit: rad/s}}` (default.yaml: every key optional),
    THEN the yaw rate is the default input with that unit (message, signal, quality flag
    kept), not "message: missing"; a message of its own still needs its signal."""
    c = load_config(write(tmp_path, "inputs: {yaw_rate: {unit: rad/s}, steer: {sign: -1}}\n"))
    default = InputSpecs()
    assert c.inputs.yaw_rate == replace(default.yaw_rate, unit="rad/s")
    assert c.inputs.steer == replace(default.steer, sign=-1.0)
    assert (c.inputs.ay, c.inputs.vx) == (default.ay, default.vx)
    c = load_config(write(tmp_path, "inputs: {vx: {invalid_signal: null}}\n"))
    assert c.inputs.vx == replace(default.vx, invalid_signal=None)
    err = error_of(tmp_path, "inputs: {yaw_rate: {message: MY_IMU, unit: rad/s}}\n")
    assert err.key == "inputs.yaw_rate.signal" and "missing" in str(err)
