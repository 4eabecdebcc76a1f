"""compander_model: ROS-free physics of an LNG re-liquefaction compander (20-DOF lateral-torsional rotor-gear model)."""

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
