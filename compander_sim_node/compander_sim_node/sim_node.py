"""compander_sim: steps compander_model.Simulator in blocks on a steady timer and publishes every sensor.

Run: ``ros2 run compander_sim_node sim [--ros-args -p real_time_factor:=0 ...]``. Interfaces: docs/node.md.

Threads: a dedicated stream thread steps and publishes the blocks on a monotonic schedule; the executor
(main thread) runs the services, the parameter callbacks and the diagnostics timer. They share the model
through one lock held for one block or one commit at a time (a waiting service goes before the next block),
so service work never delays a block by more than a commit; the total service work is capped (admission.py).
"""

from __future__ import annotations

import sys
import threading
import time

import rclpy
from compander_model.errors import DivergedError
from compander_model.recording import CHANNEL_GROUPS
from compander_model.rosbag2 import WriterError
from compander_model.validate import shown
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from compander_sim_node import params
from compander_sim_node.admission import Admission, HandOffLock
from compander_sim_node.convert import SampleClock, clock_msg, fault_state_msg, start_text
from compander_sim_node.diagnostics import PacingReport, diagnostic_array
from compander_sim_node.fault_services import FaultServices
from compander_sim_node.model_setup import (
    TIMELINE_RECORD,
    ConfigError,
    TimelineSpill,
    build_simulator,
    declare_parameters,
    make_noise,
    run_description,
)
from compander_sim_node.outputs import BlockMessages, Outputs
from compander_sim_node.pacing import Pacer
from compander_sim_node.recorder import open_recorder
from compander_sim_node.signals import stop_event

NS = 1_000_000_000
MAX_WAIT_S = 0.1  # the stream thread checks for a stop request at least this often
# waited on when wait_for_acks_s > 0: every waveform group, the keyphasor events and the joint states
FLOW_CONTROLLED = (*(g.name for g in CHANNEL_GROUPS), "keyphasor", "joints")
MAX_PARAMETERS_PER_SET = 32  # parameters in one set_parameters request
SWITCH_INTERVAL_S = 0.001  # GIL hand-over: the stepping thread waits at most ~1 ms for a busy service thread


class CompanderSimNode(Node):
    def __init__(self, **kwargs):
        super().__init__(params.NODE_NAME, **kwargs)
        try:
            self._setup()
        except ConfigError:
            self.destroy_node()
            raise

    # ----------------------------------------------------------------- set-up
    def _setup(self) -> None:
        values = declare_parameters(self, params.load_defaults())
        self.values = values
        self.lock = HandOffLock()  # the model, the pacer and the outputs: held for one block or one commit
        self.admission = Admission(behind_s=self._behind_s)  # changes that rebuild wait while the stream is late
        self.model_errors, self._model_error = 0, ""
        self.sim = build_simulator(values)
        # the first discretisation and mesh excitation are built now, not in the first block: that block took
        # ~0.1 s in a fresh process (0.25 s under load), so the first dozen paced blocks started late
        self.sim.prepare()
        fs = self.sim.fs_hz
        self.block_n = max(1, round(values["block_duration_s"] * fs))
        self.samples = SampleClock(self.get_clock().now().nanoseconds, fs)
        # a failed recording is reported at once; emit() runs under the lock, so the report must not take it again
        self.out = Outputs(self, self._open_recorder(), lambda _reason: self._publish_diagnostics())
        self.block_messages = BlockMessages(self.sim, self.samples, values["joint_state_rate_hz"])
        self.pacer = Pacer(round(self.block_n * NS / fs), values["real_time_factor"])
        self.timeline = TimelineSpill()  # the fault timeline leaves memory for the bag as it grows
        self._clock_on = False
        self._clock_on = self._wants_clock(values["real_time_factor"])
        self.blocks = 0
        self.ack_timeouts = 0
        self._ack_timeout_ns = round(values["wait_for_acks_s"] * NS)
        self._diag_last = (time.monotonic_ns(), self.sim.sample_index, 0, 0)
        control = values["enable_control_services"]
        self.fault_services = FaultServices(
            self, self.sim, self.lock, self._publish_fault_state, self.admission, control
        )
        self._publish_fault_state(self.sim.sample_index, start_text(self.sim.active_faults))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wake, self._stop_stream = threading.Event(), threading.Event()
        self._stream = threading.Thread(target=self._run_stream, name="compander_stream", daemon=True)
        self.stream_failed = threading.Event()
        self.create_timer(values["diagnostics_period_s"], self._on_diag_timer, clock=steady)
        self.add_pre_set_parameters_callback(lambda ps: [params.as_double(p) for p in ps])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"simulating at fs {fs:g} Hz, {self.block_n} samples per block, "
            f"real_time_factor {values['real_time_factor']:g}, probes in {self.sim.probe_unit}"
        )

    def _open_recorder(self):
        try:
            recorder = open_recorder(self.values, run_description(self.values, self.sim))
        except ImportError as exc:
            raise ConfigError(f"record is true but a recording package is missing: {exc} (pip install mcap)") from None
        except (WriterError, OSError) as exc:
            # record:=true was asked for: running without the recording would lose the run silently
            raise ConfigError(f"record_dir / recording: {exc}") from None
        if recorder is not None:
            self.get_logger().info(f"recording to {recorder.path}")
        return recorder

    def _behind_s(self) -> float:
        """How far the stream is behind its schedule (s; 0 when unpaced), read by the serving thread."""
        return self.pacer.lag_ns(self.blocks, time.monotonic_ns()) / NS

    def _wants_clock(self, rtf: float) -> bool:
        mode = self.values["publish_clock"]
        return mode == "always" or (mode == "auto" and (rtf != 1.0 or self._clock_on))

    # -------------------------------------------------------------- stepping
    def start_stream(self) -> None:
        self._stream.start()

    def stop_stream(self) -> None:
        self._stop_stream.set()
        self._wake.set()
        if self._stream.is_alive():
            self._stream.join(timeout=10.0)

    def _run_stream(self) -> None:
        """The stream thread: publish every due block, sleep until the next is due (or a change wakes it)."""
        try:
            while not self._stop_stream.is_set():
                wait_s = self._step_once()
                if wait_s > 0.0:
                    self._wake.wait(min(wait_s, MAX_WAIT_S))
                    self._wake.clear()
                else:
                    self.lock.yield_to_waiters()
        except Exception as exc:  # a bug: stop the node with the reason instead of a silent dead stream
            self.get_logger().fatal(f"stream thread failed: {type(exc).__name__}: {exc}")
            self.stream_failed.set()

    def _step_once(self) -> float:
        """Publish the next block if it is due and return 0, else the seconds until it is due. The pacer is
        only touched under the lock, because a parameter change may re-anchor it at any time."""
        with self.lock:
            now = time.monotonic_ns()
            if not self.pacer.anchored:
                self.pacer.anchor(now, self.blocks)
            if not self.pacer.is_due(self.blocks, now):
                return (self.pacer.due_ns(self.blocks) - now) / NS
            if not self._publish_block():
                return 0.0  # diverged: the same samples again, from the rolled-back state
        if self._ack_timeout_ns and not self.out.wait_acked(FLOW_CONTROLLED, self._ack_timeout_ns):
            self.ack_timeouts += 1
        with self.lock:
            if self.pacer.anchored:
                self.pacer.note_done(self.blocks, time.monotonic_ns())
            self.blocks += 1
        return 0.0

    def _publish_block(self) -> bool:
        """Step and publish one block; False when the model diverged (nothing published, the next call
        produces the same samples from the healthy state the model rolled back to)."""
        try:
            block = self.sim.advance(self.block_n)
        except DivergedError as exc:
            self.model_errors += 1
            self._model_error = str(exc)
            self.get_logger().error(f"model diverged: {exc}")
            self._publish_fault_state(self.sim.sample_index, "rollback: non-finite output, every fault cleared")
            return False
        if self._clock_on:
            stamp = self.samples.ns_at(block.first_index)
            self.out.emit("clock", clock_msg(stamp), stamp)
        for key, msg, stamp in self.block_messages.messages(block):
            self.out.emit(key, msg, stamp)
        return True

    def _publish_fault_state(self, index: int, change: str) -> None:
        msg = fault_state_msg(index, change, self.sim.active_faults, self.samples)
        self.out.emit("faults", msg, self.samples.ns_at(index))
        part = self.timeline.take(self.sim)
        if part is not None:
            self.out.record_metadata(TIMELINE_RECORD, part)
        self.get_logger().info(f"fault state at sample {index}: {change}")

    # ----------------------------------------------------------- diagnostics
    def _on_diag_timer(self) -> None:
        with self.lock:
            self.out.check_recording()
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        """One /diagnostics report; the caller holds the lock (the timer, or emit() when the recording stops)."""
        now = time.monotonic_ns()
        report = self._pacing_report(now)
        stamp = self.samples.ns_at(self.sim.sample_index)
        self.out.emit("diagnostics", diagnostic_array(report, stamp), stamp)
        self.pacer.reset_max()

    def _pacing_report(self, now: int) -> PacingReport:
        t_last, idx_last, overruns_last, errors_last = self._diag_last
        idx = self.sim.sample_index
        self._diag_last = (now, idx, self.pacer.overruns, self.model_errors)
        wall = max(now - t_last, 1) / NS
        p50, p99 = self.pacer.lateness_percentiles()
        return PacingReport(
            sample_index=idx,
            blocks=self.blocks,
            real_time_factor=self.pacer.rtf,
            achieved_rtf=(idx - idx_last) / self.sim.fs_hz / wall,
            lag_s=self.pacer.lag_ns(self.blocks, now) / NS,
            last_lateness_s=self.pacer.last_lateness_ns / NS,
            max_lateness_s=self.pacer.max_lateness_ns / NS,
            p50_lateness_s=p50 / NS,
            p99_lateness_s=p99 / NS,
            overruns=self.pacer.overruns,
            new_overruns=self.pacer.overruns - overruns_last,
            tick_s=self.pacer.tick_ns() / NS,
            active_faults=len(self.sim.active_faults),
            recording=self.out.recording,
            ack_timeouts=self.ack_timeouts,
            model_errors=self.model_errors,
            new_model_errors=self.model_errors - errors_last,
            model_error=self._model_error,
            refused_requests=self.admission.refused,
        )

    # ------------------------------------------------------------ parameters
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        def refuse(reason: str) -> SetParametersResult:
            return SetParametersResult(successful=False, reason=reason)

        if len(parameters) > MAX_PARAMETERS_PER_SET:
            return refuse(f"{len(parameters)} parameters in one request; at most {MAX_PARAMETERS_PER_SET}")
        updates = {}
        for p in parameters:
            spec = params.BY_NAME.get(p.name)
            if spec is None:
                if not p.name:
                    return refuse("a parameter name is empty")
                continue  # rclpy's own parameters, e.g. use_sim_time
            if not spec.runtime:
                return refuse(f"{p.name} is fixed after start-up")
            if not self.values["enable_control_services"]:
                return refuse(f"{p.name}: runtime changes are disabled (enable_control_services is false)")
            reason = params.check(spec, params.coerce(spec, p.value))
            if reason is not None:
                return refuse(reason)
            updates[p.name] = params.coerce(spec, p.value)
        if not updates:
            return SetParametersResult(successful=True)
        reason = self.admission.refusal() or self.admission.change_refusal("speed_setpoint_hz" in updates)
        if reason is not None:
            return refuse(reason)
        t0 = time.thread_time_ns()  # this thread's CPU: waiting for the model lock is not service work
        try:
            self._apply(updates)
        except ValueError as exc:
            return refuse(str(exc))
        finally:
            self.admission.done(time.thread_time_ns() - t0)
        return SetParametersResult(successful=True)

    def _apply(self, updates: dict) -> None:
        """Apply validated runtime changes; the model may still refuse (ValueError), then nothing changed."""
        new = {**self.values, **updates}
        setpoint = None
        if "speed_setpoint_hz" in updates:
            setpoint = self.sim.check_setpoint(new["speed_setpoint_hz"])  # the stability check, outside the lock
            self.sim.prepare(setpoint)  # and the rediscretisation, instead of in the stream thread
        noise = make_noise(new) if any(name in updates for name in params.NOISE_NAMES) else False
        with self.lock:
            if setpoint is not None:
                self.sim.commit(setpoint)
            if noise is not False:
                self.sim.set_noise(noise)
            self.values = new
            if "real_time_factor" in updates:
                self._set_rtf(new["real_time_factor"])

    def _set_rtf(self, rtf: float) -> None:
        self.pacer.set_rtf(rtf)
        self._clock_on = self._wants_clock(rtf)
        self._wake.set()
        self.get_logger().info(f"real_time_factor now {rtf:g}")

    # -------------------------------------------------------------- shutdown
    def close(self) -> None:
        """Finish the recording (with the fault timeline) and log a summary."""
        try:
            rest = self.timeline.take(self.sim, final=True)
            path = self.out.close_recording({TIMELINE_RECORD: rest or {}})
        except Exception as exc:  # a failed recording must not turn a clean stop into a traceback
            self.get_logger().error(f"closing the recording failed: {exc}")
            path = "incomplete"
        where = f", bag {path}" if path else ""
        self.get_logger().info(
            f"stopped after {self.blocks} blocks ({self.sim.sample_index} samples), "
            f"{self.pacer.overruns} overruns{where}"
        )


def _spin(node: CompanderSimNode, stop: threading.Event) -> None:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        node.start_stream()
        while not stop.is_set() and rclpy.ok() and not node.stream_failed.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        node.stop_stream()
        executor.shutdown()


def usage() -> str:
    """`sim --help`: how to run it and every parameter with its default, unit and range."""
    defaults = params.load_defaults()
    lines = [
        "usage: ros2 run compander_sim_node sim [--help] [--ros-args -p NAME:=VALUE ... --params-file FILE]",
        "",
        "Real-time compander simulator node: streams probes, torsional speeds and keyphasors; fault services.",
        "Keep DDS on this host: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (README, Security).",
        "",
        "parameters (* = may change while running):",
    ]
    for spec in params.SPECS:
        allowed = spec.allowed() or spec.type_.name.lower()
        lines.append(f"  {spec.name}{' *' if spec.runtime else ''} = {defaults[spec.name]!r}: {spec.text} [{allowed}]")
    return "\n".join(lines)


def _preflight(args: list[str]) -> str | None:
    """What rclpy would turn into a traceback: a missing or malformed --params-file (one line instead)."""
    for flag, value in zip(args, args[1:], strict=False):
        if flag != "--params-file":
            continue
        try:
            import yaml

            with open(value, encoding="utf-8") as fh:
                doc = yaml.safe_load(fh)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            return f"--params-file {shown(value)}: {' '.join(str(exc).split())[:300]}"
        if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
            return f"--params-file {shown(value)}: expected 'node_name: {{ros__parameters: {{...}}}}'"
    return None


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    ours = argv[1 : argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "--help" in ours or "-h" in ours:
        print(usage())
        return 0
    log = get_logger(params.NODE_NAME)
    problem = _preflight(argv)
    if problem is not None:
        log.error(f"cannot start: {problem}")
        return 2
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl's argument / params-file errors
        log.error(f"cannot start: {' '.join(str(exc).split())[:500]}")
        return 2
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = stop_event()
    node = None
    try:
        node = CompanderSimNode()
        _spin(node, stop)
        return 1 if node.stream_failed.is_set() else 0
    except ConfigError as exc:
        log.error(f"cannot start: {exc}")
        return 2
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
