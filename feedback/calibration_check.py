"""Whether a calibration fits the sensor it reads: made for this device, recent enough, its gains still true.

A calibration file says when it was made (``created``), for which device instance
(``device_id``; files written before it did name none) and how well its curve fits
its samples (``[fit]``). Opening a source checks the first two against the device's
description and its device file's ``[calibration] max_age_days``; while in use, a
taxel whose film gain the health checks found moved (feedback/health.py) by more
than the calibration's stated uncertainty of a gain (its equilibration's
``gain_sd``) asks for recalibration. Each answer is one line for the person.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import math
import tomllib
from dataclasses import dataclass

import numpy as np

from feedback.health import TaxelFault

RECALIBRATE_SIGMAS = 3.0  # a gain beyond this many of the calibration's standard errors has moved


@dataclass(frozen=True)
class CalibrationFacts:
    """What a calibration file says of itself (None or "" where an older or foreign file does not say)."""

    sha256: str
    created: _dt.datetime | None
    device_id: str
    rms_ratio_error: float | None  # [fit] rms_ratio_error: RMS of measured minus fitted force ratio
    ratio_scatter: float | None  # [fit] ratio_scatter: that scatter per degree of freedom
    equilibration_device_id: str | None  # None: no equilibration
    equilibration_source: str = ""
    gain_sd: float | None = None  # [equilibration] gain_sd: standard error of one film gain (relative)

    @classmethod
    def of(cls, data: bytes) -> CalibrationFacts:
        """From a calibration file's bytes (as a log embeds it); what cannot be read is None."""
        sha = hashlib.sha256(data).hexdigest()
        try:
            doc = tomllib.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            return cls(sha, None, "", None, None, None)
        fit = doc.get("fit") if isinstance(doc.get("fit"), dict) else {}
        eq = doc.get("equilibration") if isinstance(doc.get("equilibration"), dict) else None
        return cls(sha, _date(doc.get("created")), str(doc.get("device_id") or ""),
                   _number(fit.get("rms_ratio_error")), _number(fit.get("ratio_scatter")),
                   None if eq is None else str(eq.get("device_id") or ""),
                   "" if eq is None else str(eq.get("source") or ""),
                   None if eq is None else _number(eq.get("gain_sd")))

    def as_dict(self) -> dict:
        return {"sha256": self.sha256, "created": None if self.created is None else self.created.isoformat(),
                "device_id": self.device_id or None, "fit_rms_ratio_error": self.rms_ratio_error,
                "fit_ratio_scatter": self.ratio_scatter,
                "equilibration": None if self.equilibration_device_id is None else {
                    "device_id": self.equilibration_device_id or None, "source": self.equilibration_source,
                    "gain_sd": self.gain_sd}}


def opening_warnings(facts: CalibrationFacts, name: str, device_id: str, max_age_days: float | None,
                     at: _dt.datetime) -> list[str]:
    """One line per reason the calibration ``name`` may not fit device ``device_id`` at time ``at``."""
    out = []
    if not facts.device_id:
        out.append(f"calibration {name} names no device (written before calibration files did): cannot check "
                   f"that it was made for {device_id or 'this sensor'}; recalibrate it with palpate calibrate "
                   "--device-id")
    elif device_id and facts.device_id != device_id:
        out.append(f"calibration {name} was made for device {facts.device_id}, not for this sensor, "
                   f"{device_id}: its films differ; calibrate this sensor (palpate calibrate --device-id "
                   f"{device_id})")
    if max_age_days is not None and facts.created is not None:
        age_days = (at - facts.created).total_seconds() / 86400.0
        if age_days > max_age_days:
            out.append(f"calibration {name} is {age_days:.0f} days old (made {facts.created.date()}), older than "
                       f"the device file's [calibration] max_age_days = {max_age_days:g}: recalibrate")
    return out


def recalibration_requests(fault: np.ndarray, fault_films: np.ndarray, departure: np.ndarray,
                           gain_sd: float | None) -> list[dict]:
    """The taxels whose film gain moved beyond the calibration's stated uncertainty.

    ``fault``, ``fault_films`` a map's ``sensor_fault`` and ``sensor_fault_films``; ``departure`` the
    health checks' log-ratio departure (``HealthMonitor.gain_departure``); ``gain_sd`` the calibration's
    standard error of one gain (None: no equilibration, no gain was calibrated: any moved gain asks).
    """
    out = []
    limit = 0.0 if gain_sd is None else RECALIBRATE_SIGMAS * math.log1p(gain_sd)
    for r, c in np.argwhere(np.asarray(fault) == TaxelFault.GAIN).tolist():
        d = float(departure[r, c])
        if not math.isfinite(d) or abs(d) <= limit:
            continue
        rigid = int(fault_films[r, c]) & 1
        out.append({"taxel": f"r{r}c{c}", "row": r, "col": c, "film": "rigid" if rigid else "total",
                    "gain": round(math.exp(d if rigid else -d), 3)})
    return out


def recalibration_text(requests: list[dict], gain_sd: float | None) -> str:
    """One line asking for recalibration, naming each taxel's film and how far its gain moved."""
    named = ", ".join(f"{q['taxel']} {q['film']} film x{q['gain']:.2f}" for q in requests)
    stated = ("the calibration has no equilibration (no film gain was calibrated)" if gain_sd is None
              else f"beyond {RECALIBRATE_SIGMAS:g} x the calibration's gain sd {100 * gain_sd:.2g} %")
    return f"recalibrate the sensor: gain moved on {named} ({stated}); masked until then"


def _date(value) -> _dt.datetime | None:
    if isinstance(value, _dt.datetime):
        d = value
    else:
        try:
            d = _dt.datetime.fromisoformat(str(value))
        except ValueError:
            return None
    return d if d.tzinfo is not None else d.replace(tzinfo=_dt.UTC)


def _number(value) -> float | None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    return float(value) if ok else None
