"""`ftsm-crane calibrate READINGS.csv --out FILE`: potentiometer gains and offsets for the serial bridge.

Eq. 41 of the paper: `raw = zeta1 q + zeta2` for the cart (q = x [m]) and the swing (q = theta
[rad]) potentiometers, fitted by least squares (`ftsm_crane_control.core.calibration.fit_potentiometer`) from
raw ADC readings taken with the cart and the payload held at known positions and angles.

Input CSV, one reading per row (several readings at one position are fine and average the noise);
lines starting with `#` are comments::

    joint,position,raw
    cart,0.0,201
    cart,0.5,1102
    swing,-0.3,1787
    swing,0.0,2049

Output: the serial bridge's parameter file (`serial_bridge: ros__parameters:` with
`cart_gain`, `cart_offset`, `swing_gain`, `swing_offset`), alone or merged into `--base`. The
keys are the bridge's (ftsm_crane_bridge/config/serial_bridge.yaml); this module does not import
the bridge package, so the bridge's tests check that it loads what is written here.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ftsm_crane_control.core.calibration import Fit, fit_potentiometer
from ftsm_crane_sim.errors import SimError

__all__ = ["register", "run", "read_readings", "calibrate", "JointFit", "BRIDGE_NODE", "JOINTS", "bridge_yaml"]

BRIDGE_NODE = "serial_bridge"  # node name of the serial bridge's parameter file
JOINTS = {"cart": "m", "swing": "rad"}  # joint -> unit of its position; keys `<joint>_gain`, `<joint>_offset`
DEFAULT_MAX_RMS_FRACTION = 0.01  # rms residual above 1 % of the readings' span: not a linear potentiometer
MIN_SPAN_COUNTS = 20.0  # readings spanning fewer counts than this: the potentiometer does not follow the joint


@dataclass(frozen=True)
class JointFit:
    joint: str
    fit: Fit
    readings: int
    positions: int  # distinct positions
    span_counts: float  # max - min of the raw readings

    @property
    def unit(self) -> str:
        return JOINTS[self.joint]

    @property
    def rms_residual_si(self) -> float:
        """rms residual in m or rad."""
        return self.fit.rms_residual / abs(self.fit.gain)

    @property
    def max_residual_si(self) -> float:
        return self.fit.max_residual / abs(self.fit.gain)


def read_readings(path: Path, *, adc_bits: int) -> dict[str, tuple[list[float], list[float]]]:
    """Positions and raw counts per joint; ValueError names the file, line and what is wrong."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise SimError(f"cannot read {path}: {exc.strerror}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise SimError(f"{path} holds no readings; expected a CSV with header joint,position,raw")
    reader = csv.DictReader(lines)
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in ("joint", "position", "raw") if c not in header]
    if missing:
        raise SimError(f"{path}: the header must name the columns joint,position,raw; missing {missing} "
                         f"(got {header})")
    full_scale = (1 << adc_bits) - 1
    out: dict[str, tuple[list[float], list[float]]] = {j: ([], []) for j in JOINTS}
    for i, row in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
        joint = row["joint"].lower()
        where = f"{path} line {i}"
        if joint not in JOINTS:
            raise SimError(f"{where}: joint {row['joint']!r} is neither 'cart' nor 'swing'")
        try:
            q, raw = float(row["position"]), float(row["raw"])
        except ValueError:
            raise SimError(f"{where}: position {row['position']!r} and raw {row['raw']!r} must be numbers") from None
        if not (math.isfinite(q) and math.isfinite(raw)):
            raise SimError(f"{where}: position and raw must be finite, got {row['position']}, {row['raw']}")
        if not 0.0 <= raw <= full_scale:
            raise SimError(f"{where}: raw {raw:g} is outside the {adc_bits}-bit ADC range 0..{full_scale} "
                             "(set --adc-bits to the ADC's resolution)")
        if raw in (0.0, float(full_scale)):
            raise SimError(
                f"{where}: raw {raw:g} sits at the ADC limit, so the {joint} potentiometer is out of range at "
                f"{q:g} {JOINTS[joint]} and the reading says nothing about its position; re-mount or re-centre "
                "the potentiometer, or leave out readings beyond its range")
        out[joint][0].append(q)
        out[joint][1].append(raw)
    return out


def calibrate(readings: dict[str, tuple[list[float], list[float]]], *, max_rms: float | None = None) -> list[JointFit]:
    """One least-squares fit per joint that has readings; ValueError when they cannot calibrate it."""
    if not any(q for q, _ in readings.values()):
        raise SimError("no readings for either potentiometer")
    fits = []
    for joint, (q, raw) in readings.items():
        if not q:
            continue  # only the other potentiometer is being calibrated
        unit = JOINTS[joint]
        distinct = len(set(q))
        if distinct < 2:
            raise SimError(f"{joint}: readings at only one position ({q[0]:g} {unit}); take readings at two or "
                             "more known positions, spread over the working range (more points average noise "
                             "and show non-linearity)")
        span = max(raw) - min(raw)
        if span < MIN_SPAN_COUNTS:
            raise SimError(f"{joint}: the raw readings span only {span:g} counts over {min(q):g} .. {max(q):g} "
                             f"{unit}; the potentiometer does not follow the joint (wiring, or a slipping coupling?)")
        fit = fit_potentiometer(q, raw)
        limit = max_rms if max_rms is not None else DEFAULT_MAX_RMS_FRACTION * span
        if fit.rms_residual > limit:
            raise SimError(
                f"{joint}: the readings are not on a line: rms residual {fit.rms_residual:.3g} counts "
                f"(max {fit.max_residual:.3g}) exceeds {limit:.3g} counts; check for swapped columns, wrong "
                "positions or a non-linear potentiometer (--max-rms raises the limit)")
        fits.append(JointFit(joint, fit, len(q), distinct, span))
    return fits


def bridge_yaml(fits: list[JointFit], base: dict[str, Any] | None = None, node: str = BRIDGE_NODE) -> dict[str, Any]:
    """The parameter file's content: `base` (if any) with the calibration keys replaced."""
    doc: dict[str, Any] = dict(base) if base else {}
    # The node's section, under its name or the `/**` wildcard the shipped file uses (it follows the node).
    key = next((k for k in (node, f"/{node}", "/**", "**") if k in doc), node)
    section = doc.get(key) if base else None
    if base is not None and not (isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict)):
        raise SimError(f"the base parameter file has no '{node}: ros__parameters:' section (nor a '/**:' one)")
    params: dict[str, Any] = dict(section["ros__parameters"]) if isinstance(section, dict) else {}
    for f in fits:
        params[f"{f.joint}_gain"] = round(f.fit.gain, 6)
        params[f"{f.joint}_offset"] = round(f.fit.offset, 4)
    doc[key] = {"ros__parameters": params}
    return doc


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate", help="fit the potentiometers (eq. 41) from raw readings; writes the bridge's parameters",
        description="Least-squares fit of raw = gain * position + offset for the cart and swing potentiometers "
                    "from a CSV of readings at known positions (columns joint,position,raw; joint cart [m] or "
                    "swing [rad]); writes the serial bridge's parameter file and reports the fit residuals.")
    p.add_argument("readings", type=Path, help="CSV with columns joint,position,raw")
    p.add_argument("--out", type=Path, required=True, help="parameter file to write (serial_bridge YAML)")
    p.add_argument("--base", type=Path,
                   help="start from this serial_bridge parameter file (e.g. config/serial_bridge.yaml) and replace "
                        "only the calibration; without it the file holds only the four calibration keys")
    p.add_argument("--adc-bits", type=int, default=12, help="ADC resolution; readings at 0 or full scale are "
                                                           "refused (default 12)")
    p.add_argument("--max-rms", type=float,
                   help="largest accepted rms residual [counts] (default 1 %% of the readings' span)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.adc_bits <= 24:
        raise SimError(f"--adc-bits must be in 1..24, got {args.adc_bits}")
    if args.max_rms is not None and not (math.isfinite(args.max_rms) and args.max_rms > 0.0):
        raise SimError(f"--max-rms must be a positive number of counts, got {args.max_rms}")
    base = None
    if args.base is not None:
        try:
            base = yaml.safe_load(args.base.read_text())
        except OSError as exc:
            raise SimError(f"cannot read --base {args.base}: {exc.strerror}") from None
        except yaml.YAMLError as exc:
            raise SimError(f"--base {args.base} is not valid YAML: {exc}") from None
        if not isinstance(base, dict):
            raise SimError(f"--base {args.base} must map node names to 'ros__parameters'")
    fits = calibrate(read_readings(args.readings, adc_bits=args.adc_bits), max_rms=args.max_rms)
    doc = bridge_yaml(fits, base)
    print(f"{args.readings}: eq. 41 raw = gain * q + offset, least squares")
    print(f"  {'joint':6s} {'gain':>12s} {'offset':>10s} {'n':>4s} {'pos':>4s} {'rms':>8s} {'max':>8s}  residual")
    for f in fits:
        u = f.unit
        print(f"  {f.joint:6s} {f.fit.gain:12.4f} {f.fit.offset:10.3f} {f.readings:4d} {f.positions:4d} "
              f"{f.fit.rms_residual:8.3f} {f.fit.max_residual:8.3f}  counts = {f.rms_residual_si:.3g} / "
              f"{f.max_residual_si:.3g} {u} (rms / max); 1 count = {1.0 / abs(f.fit.gain):.3g} {u}")
    header = (f"# serial_bridge potentiometer calibration (eq. 41) from {args.readings.name} by `ftsm-crane "
              f"calibrate`\n" + "".join(
                  f"# {f.joint}: rms residual {f.fit.rms_residual:.3g} counts = {f.rms_residual_si:.3g} {f.unit}, "
                  f"max {f.fit.max_residual:.3g} counts, {f.readings} readings at {f.positions} positions\n"
                  for f in fits))
    try:
        args.out.write_text(header + yaml.safe_dump(doc, sort_keys=False))
    except OSError as exc:
        raise SimError(f"cannot write {args.out}: {exc.strerror}") from None
    print(f"wrote {args.out}; use it with: serial_bridge --ros-args --params-file {args.out}", file=sys.stderr)
    return 0
