"""The inject / clear / list services. Faults take effect at the next sample the simulator produces.

The handlers run in the node's service callback group, beside the stepping thread: the costly checks of a
request (validation, stability, motor torque) and the new discretisation (Simulator.prepare) run without the model
lock, only the commit holds it. Every request is answered; an overloaded node answers with a refusal
(compander_sim_node.admission).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from compander_interfaces.srv import ClearFault, InjectFault, ListFaults
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from compander_model import Simulator
from compander_sim_node.admission import Admission
from compander_sim_node.convert import active_fault_msg, clear_text, describe_fault, inject_text
from compander_sim_node.fault_requests import allowed_hint, build_spec, check_clear

SERVICES = {
    "inject": "compander/inject_fault",
    "clear": "compander/clear_fault",
    "list": "compander/list_faults",
}
# Deep request queue: a burst of simultaneous requests is queued and answered, not dropped (the default
# services QoS keeps only 10, so 290 of 300 simultaneous requests went unanswered).
SERVICE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


class FaultServices:
    """Service handlers in the node's default callback group (with the parameter services, never with the
    stream); ``on_change(sample_index, change_text)`` is called under ``lock`` after every change.

    ``control``: False offers only list_faults (a stream-only node)."""

    def __init__(
        self,
        node: Node,
        sim: Simulator,
        lock: Any,
        on_change: Callable[[int, str], None],
        admission: Admission,
        control: bool = True,
    ) -> None:
        self._sim = sim
        self._lock = lock
        self._on_change = on_change
        self._admission = admission
        self._logger = node.get_logger()
        if control:
            node.create_service(InjectFault, SERVICES["inject"], self._guarded(self._inject), qos_profile=SERVICE_QOS)
            node.create_service(ClearFault, SERVICES["clear"], self._guarded(self._clear), qos_profile=SERVICE_QOS)
        node.create_service(ListFaults, SERVICES["list"], self._guarded(self._list), qos_profile=SERVICE_QOS)

    def _guarded(self, handler):
        """Answer at once when overloaded; charge the time a request took; never let an exception escape."""

        def serve(request, response):
            reason = self._admission.refusal()
            if reason is not None:
                return self._refuse(response, handler.__name__.strip("_"), reason)
            t0 = time.thread_time_ns()  # this thread's CPU: waiting for the model lock is not service work
            try:
                return handler(request, response)
            except Exception as exc:  # a bug must cost one refused request, not the node
                text = f"internal error {type(exc).__name__}: {exc}"
                self._logger.error(f"{handler.__name__.strip('_')}: {text}")
                return self._refuse(response, handler.__name__.strip("_"), text)
            finally:
                self._admission.done(time.thread_time_ns() - t0)

        return serve

    @staticmethod
    def _refuse(response, what: str, text: str):
        if hasattr(response, "success"):
            response.success = False
            response.message = f"{what} refused: {text}"
            response.effective_sample_index = 0  # nothing changed, so no sample is affected
        return response

    def _refused(self, response, what: str, exc: ValueError, hint: str):
        text = str(exc)  # RequestError, or the model's FaultError naming field and range
        return self._refuse(response, what, text + ("" if "allowed" in text else f" ({hint})"))

    def _inject(self, request, response):
        try:
            spec = build_spec(request.kind, request.target, request.parameter_names, request.parameter_values)
            pending = self._sim.check_inject(spec)  # the costly checks, outside the lock
        except ValueError as exc:
            return self._refused(response, "inject", exc, allowed_hint(request.kind))
        reason = self._admission.change_refusal()
        if reason is not None:
            return self._refuse(response, "inject", reason)
        self._sim.prepare(pending)  # the rediscretisation, here instead of in the stream thread
        with self._lock:
            try:
                rec = self._sim.commit(pending)
            except ValueError as exc:
                return self._refused(response, "inject", exc, allowed_hint(request.kind))
            self._on_change(rec.start_index, inject_text(rec))
        response.success = True
        response.fault_id = rec.id
        response.effective_sample_index = rec.start_index
        response.message = f"fault {rec.id} {describe_fault(rec)} active from sample {rec.start_index}"
        return response

    def _clear(self, request, response):
        hint = "set all=true to clear every fault"
        try:
            check_clear(self._sim, request.fault_id, request.all)
        except ValueError as exc:
            return self._refused(response, "clear", exc, hint)
        ids = [r.id for r in self._sim.active_faults] if request.all else [request.fault_id]
        if not ids:
            response.success = True
            response.message = "no fault was active; nothing changed"
            response.effective_sample_index = self._sim.sample_index
            return response
        reason = self._admission.change_refusal()
        if reason is not None:
            return self._refuse(response, "clear", reason)
        self._sim.prepare(clear=tuple(ids))  # the rediscretisation, here instead of in the stream thread
        with self._lock:
            try:  # again under the lock: a rollback of the stream may have cleared the faults meanwhile
                check_clear(self._sim, request.fault_id, request.all)
            except ValueError as exc:
                return self._refused(response, "clear", exc, hint)
            if request.all:
                ids, index = self._sim.clear_all()
            else:
                ids, index = [request.fault_id], self._sim.clear(request.fault_id)
            listed = ",".join(str(i) for i in ids)
            self._on_change(int(index), clear_text(ids))
        response.success = True
        response.cleared_ids = [int(i) for i in ids]
        response.effective_sample_index = int(index)
        response.message = f"cleared fault(s) {listed} from sample {index}"
        return response

    def _list(self, request, response):
        del request
        with self._lock:
            active, index = self._sim.active_faults, self._sim.sample_index
        response.active = [active_fault_msg(r) for r in active]
        response.sample_index = index
        return response
