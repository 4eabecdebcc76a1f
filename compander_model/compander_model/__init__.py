"""compander_model: ROS-free physics of an LNG re-liquefaction compander (20-DOF lateral-torsional rotor-gear model)."""

import importlib.util as _util
import os as _os
import sys as _sys

if _util.find_spec("threadpoolctl") is None and "numpy" not in _sys.modules:
    # Without threadpoolctl (see _blas.py) the only way to keep BLAS single-threaded is before numpy loads.
    _os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .errors import FaultError, ModelError, ParameterError, UnstableModelError
from .faults import FAULT_KINDS, FaultEvent, FaultRecord, FaultSpec, parse_fault
from .params import BEARINGS, INERTIAS, SHAFTS, STAGES, Parameters, load_parameters
from .sensors import PROBE_CHANNELS, KeyphasorEvent
from .simulator import SPEED_CHANNELS, Block, Simulator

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
