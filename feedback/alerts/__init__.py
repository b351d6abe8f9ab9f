"""Safety alerts: each kind one class in one module of this package, found by name.

``alert_kind(name)`` gives a kind (an unknown name is an error), ``alert_kinds()``
all of them, most urgent first; ``AlertMonitor`` runs them on the pipeline's
hops. Kinds: ``overforce``, ``vessel``, ``sensor_lost``, ``stiff_spot``,
``stiff_tissue`` (a notice). docs/pipeline.md ("Alerts") says what each means,
its thresholds and their basis.
"""

from feedback.alerts.base import (
    AlertContext,
    AlertKind,
    CuePolicy,
    HopInputs,
    Note,
    Sound,
    alert_kind,
    alert_kinds,
    register,
    sounds,
)
from feedback.alerts.monitor import AlertMonitor, AlertSettings, AlertUpdate

__all__ = ["AlertContext", "AlertKind", "AlertMonitor", "AlertSettings", "AlertUpdate", "CuePolicy",
           "HopInputs", "Note", "Sound", "alert_kind", "alert_kinds", "register", "sounds"]
