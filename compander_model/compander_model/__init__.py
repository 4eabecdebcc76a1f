"""compander_model: ROS-free physics of an LNG re-liquefaction compander (20-DOF lateral-torsional rotor-gear model)."""

import importlib.util as _util
import os as _os
import sys as _sys

if _util.find_spec("threadpoolctl") is None and "numpy" not in _sys.modules:
    # Without threadpoolctl (see _blas.py) the only way to keep BLAS single-threaded is before numpy loads.
    _os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from typing import TYPE_CHECKING

from .errors import FaultError, ModelError, ParameterError, UnstableModelError

if TYPE_CHECKING:
    from .faults import FAULT_KINDS, FaultEvent, FaultRecord, FaultSpec, parse_fault
    from .params import BEARINGS, INERTIAS, SHAFTS, STAGES, Parameters, load_parameters
    from .sensors import PROBE_CHANNELS, KeyphasorEvent
    from .simulator import SPEED_CHANNELS, Block, Simulator

# The physics (numpy, scipy: ~1.5 s of CPU to import) loads on first use of one of these names, so the bag room
# (compander_model.rosbag2), the shared argument helpers and the node's replay do not pay for it (PEP 562).
_LAZY = {
    **dict.fromkeys(("FAULT_KINDS", "FaultEvent", "FaultRecord", "FaultSpec", "parse_fault"), "faults"),
    **dict.fromkeys(("BEARINGS", "INERTIAS", "SHAFTS", "STAGES", "Parameters", "load_parameters"), "params"),
    **dict.fromkeys(("PROBE_CHANNELS", "KeyphasorEvent"), "sensors"),
    **dict.fromkeys(("SPEED_CHANNELS", "Block", "Simulator"), "simulator"),
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


__version__ = "0.1.0"

__all__ = [
    "BEARINGS",
    "Block",
    "FAULT_KINDS",
    "FaultError",
    "FaultEvent",
    "FaultRecord",
    "FaultSpec",
    "INERTIAS",
    "KeyphasorEvent",
    "ModelError",
    "PROBE_CHANNELS",
    "ParameterError",
    "Parameters",
    "SHAFTS",
    "SPEED_CHANNELS",
    "STAGES",
    "Simulator",
    "UnstableModelError",
    "load_parameters",
    "parse_fault",
]
