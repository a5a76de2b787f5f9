"""YAML configuration -> typed, validated, frozen dataclasses. Read once, at the edge.

`load_config(path)` reads a YAML file with `yaml.safe_load` (`load_config()` reads the packaged
``canest/data/default.yaml``) and validates every key. Errors are `ConfigError`s naming the key
path and what was expected, e.g.
``config key 'inputs.yaw_rate.unit': expected one of deg/s, rad/s, got 'degs'``;
unknown keys are errors, with a did-you-mean.

Sections (all optional; a missing key takes its default):

    bus        interface, channel, bitrate: python-can's; the CLI's -i/-c/-b override them
    dbc        path: canest's DBC (outputs; default the packaged canest.dbc), vehicle: the DBC
               of the input frames (default: path), strict: cantools' strict loading of the
               vehicle DBC: true (errors are errors), false, or unset (null, the default):
               strictly if it loads so, else non-strictly with a logged warning naming the
               problem. Relative paths resolve against the YAML file's folder; the files
               must exist. require_protection: true refuses to start while a mapped message
               has no integrity check (default false)
    integrity  per mapped message (by its DBC name): kind (a scheme of
               `canest.frames.integrity.SCHEMES`: counter, toyota, honda, subaru, xor,
               hyundai_crc8, hyundai_nibble, hyundai_sum, vw_mqb, autosar_p1, autosar_p2,
               autosar_p5), checksum_signal, counter_signal (false: none), data_id (a number
               or a list of 16), max_delta; see docs/vehicles.md
    estimator  name: paper | paper-literal | ekf (default ekf); dt: s, fixed step (default 0.01;
               0.0005 to 0.1); and any other scalar field of `canest.core.params.Params`
               (dt and the vehicle and nominal parameters: within `canest.core.params.LIMITS`)
    vehicle, nominal, sensors, paper, ekf, guards
               exactly the fields of the matching dataclasses of `canest.core.params`, found by
               introspection (a field added there is configurable here with no change);
               numbers must be finite, bools bools, Literal fields one of their values
    inputs     yaw_rate, ay, vx, steer: message, signal (a name or a list, summed), unit, sign,
               combine (sum | mean), sign_signal (sign-magnitude), invalid_signal (a name or a
               list), invalid_values (a number or a list), steering_ratio (steer only; default
               vehicle.steering_ratio); see `canest.frames.mapping` and docs/vehicles.md. A
               missing input maps canest's own DBC (IMU_YAW_RATE.YAW_RATE, ...); an input on
               that default message takes every field it does not give from the default.
    outputs    state, stiffness, grip, handling, status: message names (default CANEST_STATE,
               ...), each a message of dbc.path sent by CANEST of its kind (checked by the
               service, which loads the DBC: `canest.service.check_outputs`)
    timeouts   yaw_rate, ay, vx, steer: s without an accepted sample before the input is stale
               (default: 5 × the message's GenMsgCycleTime, 0.1 s if it has none)
    state      path: file persisting the learned stiffness and I_z/m (default none: none),
               interval: s between saves (default 60)
    checks     the service's input plausibility checks, `InputChecks` field by field: jump,
               stuck_s, stuck_ref, stuck_move per input (a mapping yaw_rate, ay, vx, steer ->
               value; a missing input keeps its default; null turns jump / stuck_s off),
               spike_accept, stuck_ref_tau, fault_hold_s, recover_s, reset_hold_s; see
               docs/faults.md

YAML 1.1 (PyYAML) reads ``1e-4`` (no dot) as a string; a string that parses as a finite number is
accepted where a number is expected.
"""

from __future__ import annotations

import math
import re
import types
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from canest.core.params import LIMITS, Params
from canest.errors import ConfigError
from canest.frames import default_dbc_path
from canest.frames.codec import did_you_mean
from canest.frames.e2e import DEFAULT_MAX_DELTA
from canest.frames.integrity import SCHEMES, IntegritySpec
from canest.frames.mapping import (
    AY,
    COMBINE,
    INPUTS,
    UNIT_ALIASES,
    UNITS,
    YAW_RATE,
    InputSpec,
    InputSpecs,
)

ESTIMATOR_NAMES: tuple[str, ...] = ("paper", "paper-literal", "ekf")
"""The estimators `estimator.name` may choose (the DBC's ESTIMATOR value table: 0, 1, 2)."""
DEFAULT_ESTIMATOR = "ekf"
DEFAULT_DT = 0.01  # s: a car's frames come every 10 ms (Params.dt's 1 ms default is the paper's)
DEFAULT_STATE_INTERVAL = 60.0  # s between saves of the learned stiffness
DEFAULT_CONFIG_NAME = "default.yaml"

T = TypeVar("T")


@dataclass(frozen=True)
class BusConfig:
    interface: str | None = None  # python-can interface (socketcan, virtual, ...)
    channel: str | int | None = None  # e.g. vcan0
    bitrate: int | None = None  # bit/s


@dataclass(frozen=True)
class DbcConfig:
    path: Path = field(default_factory=default_dbc_path)  # canest's DBC (output frames)
    vehicle: Path = field(default_factory=default_dbc_path)  # the DBC of the input frames
    strict: bool | None = None  # vehicle DBC strict loading; None: strict, else fall back
    require_protection: bool = False  # refuse to start while a mapped message has no check


@dataclass(frozen=True)
class EstimatorConfig:
    name: str = DEFAULT_ESTIMATOR
    dt: float = DEFAULT_DT  # s


@dataclass(frozen=True)
class OutputsConfig:
    state: str = "CANEST_STATE"
    stiffness: str = "CANEST_STIFFNESS"
    grip: str = "CANEST_GRIP"
    handling: str = "CANEST_HANDLING"
    status: str = "CANEST_STATUS"


@dataclass(frozen=True)
class Timeouts:
    """s without an accepted sample before an input is stale; None = 5 × its cycle time."""

    yaw_rate: float | None = None
    ay: float | None = None
    vx: float | None = None
    steer: float | None = None

    def as_tuple(self) -> tuple[float | None, ...]:
        return tuple(getattr(self, n) for n in INPUTS)


@dataclass(frozen=True)
class InputChecks:
    """Per-input plausibility beyond the E2E check, indexed YAW_RATE, AY, VX, STEER.

    The YAML section ``checks`` (docs/faults.md); `canest.checks.InputChecker` applies them.
    A *spike* is a change between two accepted samples larger than ``jump[i]·max(1, Δt/10 ms)``:
    the sample is dropped (the last good one is held) and the input's FAULT bit is set; after
    `spike_accept` such samples in a row the new level is taken as real (a step, not a spike).
    A *stuck* input keeps exactly the same value for `stuck_s[i]` while its reference input
    `stuck_ref[i]` moves by more than `stuck_move[i]`: FAULT, the learned stiffness goes back to
    the last good values and the estimator is held (`Estimator.hold`) until the input moves.
    Every FAULT bit stays set `fault_hold_s` after its cause ends; v_y and r are valid again
    only after `recover_s` of healthy inputs.
    ``math.inf`` (YAML ``null``) in `jump` or `stuck_s`, -1 (``null``) in `stuck_ref`: no check.
    """

    jump: tuple[float, ...] = (1.0, 15.0, 3.0, 0.1)  # per 10 ms: rad/s, m/s², m/s, rad (wheel)
    spike_accept: int = 3  # consecutive jumps after which the new level is accepted
    stuck_s: tuple[float, ...] = (0.5, 0.5, math.inf, 1.0)  # s unchanged (V_x: never checked)
    stuck_ref: tuple[int, ...] = (AY, YAW_RATE, -1, YAW_RATE)  # the input that must move
    stuck_move: tuple[float, ...] = (0.5, 0.05, math.inf, 0.05)  # its range: m/s², rad/s
    stuck_ref_tau: float = 0.1  # s, low-pass of the reference before its range is taken, so
    #                             that sensor noise (a_y on a real car: 0.15 m/s² RMS) is not
    #                             mistaken for a manoeuvre while a coarsely quantized yaw rate
    #                             rightly holds one value on a straight
    fault_hold_s: float = 0.5  # s a FAULT bit outlives its cause
    recover_s: float = 0.5  # s of healthy inputs before v_y, r are valid again
    reset_hold_s: float = 0.3  # s the RESET bit stays up in the status frame after a reset


@dataclass(frozen=True)
class StateConfig:
    path: Path | None = None  # persistence file of the learned stiffness, I_z/m; None = none
    interval: float = DEFAULT_STATE_INTERVAL  # s between saves


@dataclass(frozen=True)
class Config:
    bus: BusConfig = field(default_factory=BusConfig)
    dbc: DbcConfig = field(default_factory=DbcConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    params: Params = field(default_factory=lambda: Params(dt=DEFAULT_DT))
    inputs: InputSpecs = field(default_factory=InputSpecs)
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    timeouts: Timeouts = field(default_factory=Timeouts)
    state: StateConfig = field(default_factory=StateConfig)
    checks: InputChecks = field(default_factory=InputChecks)
    integrity: dict[str, IntegritySpec] = field(default_factory=dict)  # by message name
    source: Path | None = None  # the YAML file read, None if built in code


@contextmanager
def naming_the_file(config: Config) -> Iterator[None]:
    """A ConfigError raised inside (e.g. building the input mapping from the DBC) names the
    configuration's file, if it came from one and the error does not name it yet."""
    try:
        yield
    except ConfigError as err:
        if err.source is not None or config.source is None:
            raise
        raise ConfigError(err.key, err.detail, str(config.source)) from None


def default_config_path() -> Path:
    """The packaged default configuration, ``canest/data/default.yaml``."""
    return Path(str(resources.files("canest").joinpath("data", DEFAULT_CONFIG_NAME)))


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a YAML configuration (the packaged default when `path` is None)."""
    p = default_config_path() if path is None else Path(path)
    data = read_yaml(p)
    try:
        return parse_config(data, base_dir=p.resolve().parent, source=p)
    except ConfigError as err:
        raise ConfigError(err.key, err.detail, str(p)) from None


MAX_CONFIG_BYTES = 1 << 20
"""A configuration is a few kB; a larger file is not one (and is not read whole)."""


@dataclass(frozen=True)
class HugeInt:
    """An integer in the YAML too long for Python's ``int()`` (over 4300 digits): kept as its
    length, so that the validation names its key instead of ``int()`` naming nothing."""

    digits: int

    def __repr__(self) -> str:
        return f"an integer of {self.digits} digits"


class _Loader(yaml.SafeLoader):
    """`yaml.safe_load`'s loader, with `HugeInt` for integers ``int()`` refuses."""


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    try:
        return yaml.SafeLoader.construct_yaml_int(loader, node)
    except ValueError:
        return HugeInt(len(str(node.value)))


_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)


def read_yaml(path: Path) -> Any:
    """The YAML document of a file (safe loading), or a one-line ConfigError naming the file.

    The error never quotes the file (a mistaken path may name a password file): it says what
    was expected and where (line, column), e.g. ``expected valid YAML, got mapping values are
    not allowed here at line 3, column 9``."""
    source = str(path)
    try:
        if not path.is_file():
            raise ConfigError(
                "",
                "expected a readable YAML file, got "
                + (
                    "a folder"
                    if path.is_dir()
                    else "no such file"
                    if not path.exists()
                    else "something that is no regular file"
                ),
                source,
            )
        with path.open("rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as err:
        raise ConfigError(
            "", f"expected a readable YAML file, got: {err.strerror or err}", source
        ) from err
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(
            "", f"expected a configuration of at most {MAX_CONFIG_BYTES} bytes, got more", source
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            "",
            f"expected UTF-8 text, got the byte {raw[err.start]:#04x} at offset {err.start}",
            source,
        ) from None
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(
            "", f"expected valid YAML, got {err.problem or err.context}{where}", source
        ) from None
    except yaml.YAMLError as err:
        raise ConfigError("", f"expected valid YAML, got a {type(err).__name__}", source) from None
    except RecursionError:
        raise ConfigError(
            "", "expected YAML nested a few hundred levels deep at most, got deeper", source
        ) from None


def parse_config(data: Any, base_dir: Path | None = None, source: Path | None = None) -> Config:
    """Validate an already-parsed YAML document (None or a mapping) into a `Config`.

    Relative paths resolve against `base_dir` (default: the working directory).
    """
    base = Path.cwd() if base_dir is None else base_dir
    top = _mapping(data, "")
    params_sections = _params_sections()
    _check_keys(
        top,
        (
            "bus",
            "dbc",
            "estimator",
            "inputs",
            "outputs",
            "timeouts",
            "state",
            "checks",
            "integrity",
            *params_sections,
        ),
        "",
    )
    estimator, scalars = _estimator(top.get("estimator"))
    sections: dict[str, Any] = {
        name: _dataclass_section(cls, top.get(name), name) for name, cls in params_sections.items()
    }
    for key in LIMITS:  # the physical ranges of canest.core.params
        section, _, name = key.partition(".")
        if section in sections:
            _in_range(key, getattr(sections[section], name), "a value")
    params = Params(dt=estimator.dt, **scalars, **sections)
    return Config(
        bus=_bus(top.get("bus")),
        dbc=_dbc(top.get("dbc"), base),
        estimator=estimator,
        params=params,
        inputs=_inputs(top.get("inputs"), params.vehicle.steering_ratio),
        outputs=_dataclass_section(OutputsConfig, top.get("outputs"), "outputs"),
        timeouts=_timeouts(top.get("timeouts")),
        state=_state(top.get("state"), base),
        checks=_checks(top.get("checks")),
        integrity=_integrity(top.get("integrity")),
        source=source,
    )


# --- sections ---------------------------------------------------------------------------------


def _params_sections() -> dict[str, type]:
    """Params' dataclass-typed fields: each is a YAML section of the same name."""
    hints = get_type_hints(Params)
    return {f.name: hints[f.name] for f in fields(Params) if is_dataclass(hints[f.name])}


def _estimator(data: Any) -> tuple[EstimatorConfig, dict[str, Any]]:
    d = _mapping(data, "estimator")
    hints = get_type_hints(Params)
    scalar = [f.name for f in fields(Params) if not is_dataclass(hints[f.name])]
    _check_keys(d, ("name", *scalar), "estimator")
    name = _choice(d.get("name", DEFAULT_ESTIMATOR), "estimator.name", ESTIMATOR_NAMES)
    values = {n: _coerce(hints[n], d[n], f"estimator.{n}") for n in scalar if n in d}
    dt = float(values.pop("dt", DEFAULT_DT))
    _in_range("estimator.dt", dt, "a step")
    return EstimatorConfig(name=name, dt=dt), values


def _bus(data: Any) -> BusConfig:
    d = _mapping(data, "bus")
    _check_keys(d, ("interface", "channel", "bitrate"), "bus")
    interface = _optional(d.get("interface"), "bus.interface", _string)
    channel = d.get("channel")
    if channel is not None and (isinstance(channel, bool) or not isinstance(channel, str | int)):
        raise ConfigError("bus.channel", f"expected a channel name or number, got {_got(channel)}")
    bitrate = _optional(d.get("bitrate"), "bus.bitrate", _integer)
    if bitrate is not None and bitrate <= 0:
        raise ConfigError("bus.bitrate", f"expected a bitrate > 0 bit/s, got {bitrate}")
    return BusConfig(interface=interface, channel=channel, bitrate=bitrate)


def _dbc(data: Any, base: Path) -> DbcConfig:
    d = _mapping(data, "dbc")
    _check_keys(d, ("path", "vehicle", "strict", "require_protection"), "dbc")
    path = _existing_file(d["path"], "dbc.path", base) if "path" in d else default_dbc_path()
    vehicle = _existing_file(d["vehicle"], "dbc.vehicle", base) if "vehicle" in d else path
    strict = _optional(d.get("strict"), "dbc.strict", _boolean)
    require = _boolean(d.get("require_protection", False), "dbc.require_protection")
    return DbcConfig(path=path, vehicle=vehicle, strict=strict, require_protection=require)


_INTEGRITY_KEYS = ("kind", "checksum_signal", "counter_signal", "data_id", "max_delta")


def _integrity(data: Any) -> dict[str, IntegritySpec]:
    """The ``integrity`` section: message name -> its check (`IntegritySpec`). Whether the
    message is mapped and has the signals is checked where the DBC is loaded
    (`canest.checks.build_integrity`)."""
    d = _mapping(data, "integrity")
    out: dict[str, IntegritySpec] = {}
    for name, spec in d.items():
        key = f"integrity.{name}"
        m = _mapping(spec, key)
        _check_keys(m, _INTEGRITY_KEYS, key)
        if "kind" not in m:
            raise ConfigError(f"{key}.kind", f"missing; expected one of {', '.join(SCHEMES)}")
        kind = _choice(m["kind"], f"{key}.kind", tuple(SCHEMES))
        checksum = _optional(m.get("checksum_signal"), f"{key}.checksum_signal", _string)
        counter = m.get("counter_signal")
        if counter is False:
            counter = ""
        elif counter is not None:
            counter = _string(counter, f"{key}.counter_signal")
        raw = m.get("data_id")
        items = [] if raw is None else raw if isinstance(raw, list) else [raw]
        ids = tuple(
            _integer(v, f"{key}.data_id" + (f"[{i}]" if isinstance(raw, list) else ""))
            for i, v in enumerate(items)
        )
        delta = _integer(m.get("max_delta", DEFAULT_MAX_DELTA), f"{key}.max_delta")
        out[name] = IntegritySpec(kind, checksum, counter, ids, delta)
    return out


def _inputs(data: Any, default_ratio: float) -> InputSpecs:
    d = _mapping(data, "inputs")
    _check_keys(d, INPUTS, "inputs")
    defaults = InputSpecs()
    specs: dict[str, InputSpec] = {}
    for name in INPUTS:
        if name in d:
            specs[name] = _input_spec(name, d[name], f"inputs.{name}", default_ratio)
        else:
            spec = getattr(defaults, name)
            specs[name] = replace(spec, steering_ratio=default_ratio) if name == "steer" else spec
    return InputSpecs(**specs)


def _input_spec(name: str, data: Any, key: str, default_ratio: float) -> InputSpec:
    d = _input_fields(name, data, key)
    message = _string(d["message"], f"{key}.message")
    signals = _names(d["signal"], f"{key}.signal")
    unit = d["unit"]
    unit = _choice(
        UNIT_ALIASES.get(unit, unit) if isinstance(unit, str) else unit,
        f"{key}.unit",
        tuple(UNITS[name]),
    )
    sign = _number(d.get("sign", 1), f"{key}.sign")
    if sign not in (1.0, -1.0):
        raise ConfigError(f"{key}.sign", f"expected 1 or -1, got {_got(d['sign'])}")
    ratio = _number(d.get("steering_ratio", default_ratio), f"{key}.steering_ratio")
    if "steering_ratio" in d:
        _in_range(f"{key}.steering_ratio", ratio, "a ratio", "vehicle.steering_ratio")
    invalid, invalid_values = _invalid_flag(d, key, signals)
    sign_signal = _optional(d.get("sign_signal"), f"{key}.sign_signal", _string)
    if sign_signal is not None and sign_signal in signals:
        raise ConfigError(
            f"{key}.sign_signal",
            f"expected a signal other than the value's {', '.join(signals)}, "
            f"got {_quote(sign_signal)}",
        )
    combine = _choice(d.get("combine", "sum"), f"{key}.combine", COMBINE)
    return InputSpec(
        message=message,
        signals=signals,
        unit=unit,
        sign=sign,
        steering_ratio=ratio if name == "steer" else 1.0,
        invalid_signal=None if not invalid else invalid[0] if len(invalid) == 1 else invalid,
        combine="mean" if combine == "mean" else "sum",
        sign_signal=sign_signal,
        invalid_values=invalid_values,
    )


def _input_fields(name: str, data: Any, key: str) -> dict[str, Any]:
    """An input's YAML mapping with only its known keys, completed by the default input's
    fields if it names the default's message; the message, signal and unit present."""
    d = _mapping(data, key)
    allowed = [
        "message",
        "signal",
        "unit",
        "sign",
        "combine",
        "sign_signal",
        "invalid_signal",
        "invalid_values",
    ]
    if name == "steer":
        allowed.append("steering_ratio")
    _check_keys(d, allowed, key)
    default: InputSpec = getattr(InputSpecs(), name)
    if d.get("message", default.message) == default.message:
        # the default input's message: a field not given is the default input's (e.g.
        # `yaw_rate: {unit: rad/s}` changes the unit only)
        d = {**_spec_fields(default), **d}
    for required in ("message", "signal", "unit"):
        if required not in d:
            raise ConfigError(
                f"{key}.{required}",
                "missing; expected a value (a message other "
                f"than the default {default.message} needs "
                f"its signal and unit)",
            )
    return d


def _invalid_flag(
    d: dict[str, Any], key: str, signals: tuple[str, ...]
) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """An input's invalid_signal names and the invalid_values that mean invalid (none: any
    non-zero value); a value signal that is its own flag needs its values."""
    invalid = (
        ()
        if d.get("invalid_signal") is None
        else _names(d["invalid_signal"], f"{key}.invalid_signal")
    )
    raw_values = d.get("invalid_values")
    invalid_values: tuple[float, ...] = ()
    if raw_values is not None:
        if not invalid:
            raise ConfigError(
                f"{key}.invalid_values",
                "expected an invalid_signal for the values to apply to, got none",
            )
        items = raw_values if isinstance(raw_values, list) else [raw_values]
        if not items:
            raise ConfigError(
                f"{key}.invalid_values", "expected a number or a non-empty list, got []"
            )
        invalid_values = tuple(
            _number(v, f"{key}.invalid_values[{i}]") for i, v in enumerate(items)
        )
    own = [n for n in invalid if n in signals]
    if own and not invalid_values:
        raise ConfigError(
            f"{key}.invalid_values",
            f"expected the values of {own[0]} that mean invalid (a value signal as "
            f"its own flag would otherwise be invalid whenever non-zero), got none",
        )
    return invalid, invalid_values


def _spec_fields(spec: InputSpec) -> dict[str, Any]:
    """An `InputSpec` as the YAML keys of an input (what `_input_spec` reads back)."""
    return {
        "message": spec.message,
        "signal": list(spec.signals),
        "unit": spec.unit,
        "sign": spec.sign,
        "combine": spec.combine,
        "sign_signal": spec.sign_signal,
        "invalid_signal": list(spec.invalid_signals) or None,
        "invalid_values": list(spec.invalid_values) or None,
    }


def _names(value: Any, key: str) -> tuple[str, ...]:
    """A signal name or a non-empty list of them."""
    if isinstance(value, list):
        if not value:
            raise ConfigError(key, "expected a signal name or a non-empty list, got []")
        return tuple(_string(s, f"{key}[{i}]") for i, s in enumerate(value))
    return (_string(value, key),)


def _timeouts(data: Any) -> Timeouts:
    t = _dataclass_section(Timeouts, data, "timeouts")
    for name in INPUTS:
        v = getattr(t, name)
        if v is not None and not v > 0.0:
            raise ConfigError(f"timeouts.{name}", f"expected a timeout > 0 s, got {v!r}")
    return t


def _state(data: Any, base: Path) -> StateConfig:
    d = _mapping(data, "state")
    _check_keys(d, ("path", "interval"), "state")
    path = None
    if d.get("path") is not None:
        p = Path(_string(d["path"], "state.path")).expanduser()
        path = p if p.is_absolute() else base / p
    interval = _number(d.get("interval", DEFAULT_STATE_INTERVAL), "state.interval")
    if not interval > 0.0:
        raise ConfigError("state.interval", f"expected an interval > 0 s, got {interval!r}")
    return StateConfig(path=path, interval=interval)


_CHECKS_PER_INPUT = ("jump", "stuck_s", "stuck_ref", "stuck_move")
"""`InputChecks` fields with one value per input: a mapping yaw_rate, ay, vx, steer -> value."""


def _checks(data: Any) -> InputChecks:
    """The ``checks`` section: `InputChecks` field by field; what is missing keeps its default."""
    d = _mapping(data, "checks")
    default = InputChecks()
    _check_keys(d, [f.name for f in fields(InputChecks)], "checks")
    values: dict[str, Any] = {}
    for name in _CHECKS_PER_INPUT:
        if name not in d:
            continue
        key = f"checks.{name}"
        per = d[name]
        if per is not None and not isinstance(per, Mapping):
            raise ConfigError(
                key,
                f"expected a mapping of {', '.join(INPUTS)} to a value each "
                f"(e.g. {{{INPUTS[0]}: ...}}), got {_got(per)}",
            )
        per = _mapping(per, key)
        _check_keys(per, INPUTS, key)
        old = getattr(default, name)
        values[name] = tuple(
            _check_value(name, per[n], f"{key}.{n}", n) if n in per else old[i]
            for i, n in enumerate(INPUTS)
        )
    if "spike_accept" in d:
        n = _integer(d["spike_accept"], "checks.spike_accept")
        if n < 1:
            raise ConfigError("checks.spike_accept", f"expected a count >= 1, got {n}")
        values["spike_accept"] = n
    if "stuck_ref_tau" in d:
        tau = _number(d["stuck_ref_tau"], "checks.stuck_ref_tau")
        if not tau > 0.0:
            raise ConfigError(
                "checks.stuck_ref_tau", f"expected a time constant > 0 s, got {tau!r}"
            )
        values["stuck_ref_tau"] = tau
    for name in ("fault_hold_s", "recover_s", "reset_hold_s"):
        if name in d:
            s = _number(d[name], f"checks.{name}")
            if s < 0.0:
                raise ConfigError(f"checks.{name}", f"expected a time >= 0 s, got {s!r}")
            values[name] = s
    checks = replace(default, **values)
    for i, inp in enumerate(INPUTS):  # a stuck check needs its reference and its range
        if not math.isfinite(checks.stuck_s[i]):
            continue
        off = f"or set checks.stuck_s.{inp}: null to turn the check off"
        if checks.stuck_ref[i] < 0:
            raise ConfigError(
                f"checks.stuck_ref.{inp}",
                f"expected the input that must move while {inp} is unchanged ({off}), got none",
            )
        if not math.isfinite(checks.stuck_move[i]):
            raise ConfigError(
                f"checks.stuck_move.{inp}",
                f"expected how far "
                f"{INPUTS[checks.stuck_ref[i]]} must "
                f"move while {inp} is unchanged ({off}), "
                f"got none",
            )
    return checks


def _check_value(field_name: str, value: Any, key: str, input_name: str) -> float | int:
    """One input's value of a per-input check (null: off; see `InputChecks`)."""
    if field_name == "stuck_ref":
        if value is None:
            return -1
        others = tuple(n for n in INPUTS if n != input_name)
        return INPUTS.index(_choice(value, key, others))
    if value is None:
        return math.inf
    x = _number(value, key)
    if field_name == "jump" and not x > 0.0:
        raise ConfigError(
            key, f"expected a change per 10 ms > 0 (or null: no spike check), got {x!r}"
        )
    if field_name == "stuck_s" and not x > 0.0:
        raise ConfigError(key, f"expected a time > 0 s (or null: no stuck check), got {x!r}")
    if field_name == "stuck_move" and x < 0.0:
        raise ConfigError(key, f"expected a range >= 0 of the reference input, got {x!r}")
    return x


# --- generic validation -----------------------------------------------------------------------


def _dataclass_section(cls: type[T], data: Any, key: str) -> T:
    """Build dataclass `cls` from a mapping whose keys are exactly (a subset of) its fields."""
    d = _mapping(data, key)
    hints = get_type_hints(cls)
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    _check_keys(d, names, key)
    values = {n: _coerce(hints[n], d[n], f"{key}.{n}") for n in names if n in d}
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:  # a __post_init__ check of the dataclass
        raise ConfigError(key, str(err)) from err


def _coerce(tp: Any, value: Any, key: str) -> Any:
    """Check `value` against the type annotation `tp` (float, int, bool, str, Literal, X | None)."""
    origin = get_origin(tp)
    if origin is Literal:
        return _choice(value, key, get_args(tp))
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(get_args(tp)):
            return None
        if len(args) == 1:
            return _coerce(args[0], value, key)
        raise ConfigError(key, f"cannot validate a value of type {tp}")
    check = _CHECKS.get(tp)
    if check is None:
        raise ConfigError(key, f"cannot validate a value of type {tp}")
    return check(value, key)


def _mapping(value: Any, key: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        if not key:  # the whole file: not quoted (a mistaken path may name a password file)
            raise ConfigError(
                key,
                f"expected the configuration to be a mapping of keys, got a {type(value).__name__}",
            )
        raise ConfigError(key, f"expected a section to be a mapping of keys, got {_got(value)}")
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise ConfigError(key, f"expected string keys, got {_got(bad[0])}")
    return dict(value)


def _check_keys(d: Mapping[str, Any], allowed: tuple[str, ...] | list[str], key: str) -> None:
    for k in d:
        if k not in allowed:
            if not _KEY_LIKE.fullmatch(k):  # no key a person wrote: not quoted (a mistaken
                where = f"in {key}" if key else "at the top"  # path may name a password file)
                raise ConfigError(
                    key,
                    f"expected the keys {', '.join(allowed)}, got one of "
                    f"{len(k)} characters that is none {where}",
                )
            path = f"{key}.{k}" if key else k
            raise ConfigError(
                path,
                f"unknown key{did_you_mean(k, allowed)}; expected one of {', '.join(allowed)}",
            )


_KEY_LIKE = re.compile(r"[A-Za-z0-9_./-]{1,40}")
"""What a configuration key that was meant as one looks like (`_check_keys` quotes it)."""


GOT_CHARS = 60
"""A value is quoted in an error up to this many characters."""


def _quote(value: Any) -> str:
    """repr(value), cut to GOT_CHARS characters."""
    text = repr(value)
    return text if len(text) <= GOT_CHARS else f"{text[:GOT_CHARS]}... ({len(text)} characters)"


def _got(value: Any) -> str:
    if isinstance(value, HugeInt):
        return repr(value)
    return f"{_quote(value)} ({type(value).__name__})"


def _in_range(key: str, value: float, what: str, limit: str | None = None) -> None:
    """ConfigError unless `value` lies in the physical range `LIMITS[limit or key]`."""
    lo, hi, unit = LIMITS[limit or key]
    if not lo <= value <= hi:
        unit_text = "" if unit == "-" else f" {unit}"
        raise ConfigError(key, f"expected {what} from {lo:g} to {hi:g}{unit_text}, got {value!r}")


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ConfigError(key, f"expected a finite number, got {_got(value)}")
    try:
        x = float(value)
    except (ValueError, OverflowError):  # OverflowError: an int beyond the floats
        raise ConfigError(key, f"expected a finite number, got {_got(value)}") from None
    if not math.isfinite(x):
        raise ConfigError(key, f"expected a finite number, got {_quote(value)}")
    return x


def _integer(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, f"expected an integer, got {_got(value)}")
    return value


def _boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(key, f"expected true or false, got {_got(value)}")
    return value


def _string(value: Any, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(key, f"expected a non-empty string, got {_got(value)}")
    return value


def _path(value: Any, key: str) -> Path:
    return Path(_string(value, key)).expanduser()


def _choice(value: Any, key: str, choices: tuple[Any, ...]) -> Any:
    # type-exact membership: `True in (1, 2)` must not pass
    if not any(type(value) is type(c) and value == c for c in choices):
        raise ConfigError(
            key,
            f"expected one of {', '.join(str(c) for c in choices)}, got {_quote(value)}"
            + (did_you_mean(value, [str(c) for c in choices]) if isinstance(value, str) else ""),
        )
    return value


def _optional(value: Any, key: str, check: Callable[[Any, str], T]) -> T | None:
    return None if value is None else check(value, key)


def _existing_file(value: Any, key: str, base: Path) -> Path:
    p = _path(value, key)
    full = p if p.is_absolute() else base / p
    if not full.is_file():
        raise ConfigError(
            key, f"expected an existing file, got {_quote(str(value))} ({_quote(str(full))[1:-1]})"
        )
    return full


_CHECKS: dict[Any, Callable[[Any, str], Any]] = {
    float: _number,
    int: _integer,
    bool: _boolean,
    str: _string,
    Path: _path,
}
