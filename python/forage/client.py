"""A client of a running `forage-sim` over iceoryx2 shared memory: the Python twin of
`forage_ipc::Client` (hello, step messages read in place, actions written into loaned samples,
goodbye), speaking the protocol that `forage-sim protocol` describes."""

from __future__ import annotations

import ctypes
import os
import time
from typing import Callable

import iceoryx2 as iox2
import numpy as np

from .protocol import Protocol

# How often the client looks for a dead simulator while it waits (the Rust side's
# LIVENESS_CHECK is 200 ms).
_WAIT_SLICE = iox2.Duration.from_millis(100)
_LIVENESS_EVERY = 0.2


class ForageError(RuntimeError):
    """Something went wrong between this process and the simulator."""


class SimulatorGone(ForageError):
    """The simulator died or shut down."""


class ProtocolMismatch(ForageError):
    """The simulator speaks another protocol version or serves another arena count."""


def _bytes_at(address: int, length: int) -> np.ndarray:
    """A writable uint8 view of `length` bytes of shared memory at `address` (no copy)."""
    return np.ctypeslib.as_array((ctypes.c_uint8 * length).from_address(address))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Client:
    """One connection to a simulator on run `run` serving `protocol.arenas` arenas.

    `alive` tells whether the simulator still runs (by default its pid is checked); a
    `VectorEnv` that started the simulator passes its own check (the process handle).
    """

    def __init__(
        self,
        run: str,
        protocol: Protocol,
        timeout: float = 30.0,
        alive: Callable[[], bool] | None = None,
        protocol_version: int | None = None,
        final_frames: bool = False,
    ) -> None:
        self.protocol = protocol
        self.run = run
        self._alive_check = alive
        self._version = protocol.version if protocol_version is None else protocol_version
        self._flags = protocol.flags["final_frames"] if final_frames else 0
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(protocol.roles["client"]))
            .create(iox2.ServiceType.Ipc)
        )
        deadline = time.monotonic() + timeout
        self._steps_service = self._open(lambda b: self._pubsub(b), "steps", deadline)
        self._actions_service = self._open(lambda b: self._pubsub(b), "actions", deadline)
        self._steps_ready = self._open(lambda b: b.event(), "steps_ready", deadline)
        self._actions_ready = self._open(lambda b: b.event(), "actions_ready", deadline)
        self._subscriber = self._steps_service.subscriber_builder().create()
        self._listener = self._steps_ready.listener_builder().create()
        self._notifier = self._actions_ready.notifier_builder().create()
        self._publisher = (
            self._actions_service.publisher_builder()
            .initial_max_slice_len(protocol.action_len)
            .create()
        )
        self._sample: iox2.Sample | None = None
        self.server_pid = 0
        self.step_count = 0
        self._hello(deadline, timeout)

    # Set-up ---------------------------------------------------------------------------------

    def _pubsub(self, builder: "iox2.ServiceBuilder") -> "iox2.ServiceBuilderPublishSubscribe":
        return builder.publish_subscribe(iox2.Slice[ctypes.c_uint8]).payload_alignment(
            iox2.Alignment.new(self.protocol.align)
        )

    def _open(self, pattern, role: str, deadline: float):
        """Opens service `role`, waiting for the simulator to create it."""
        name = iox2.ServiceName.new(self.protocol.service(role, self.run))
        while True:
            try:
                return pattern(self._node.service_builder(name)).open()
            except Exception as e:  # iceoryx2 raises its own open errors
                if not self._simulator_alive(before_hello=True):
                    raise SimulatorGone(f"the simulator of run {self.run!r} exited before it served") from e
                if time.monotonic() > deadline:
                    raise ForageError(
                        f"no simulator on run {self.run!r} (service {name} does not open: {e}): "
                        f"start one with `forage-sim serve --run {self.run}`"
                    ) from e
                time.sleep(0.05)

    def _header(self, kind: str) -> np.ndarray:
        h = np.zeros(1, dtype=self.protocol.header)
        h["magic"] = self.protocol.magic
        h["version"] = self._version
        h["kind"] = self.protocol.kinds[kind]
        h["pid"] = os.getpid()
        return h

    def _send(self, header: np.ndarray, length: int, fill: Callable[[np.ndarray], None] | None = None) -> None:
        sample = self._publisher.loan_slice_uninit(length)
        buffer = _bytes_at(sample.payload().as_ptr(), length)
        buffer[: self.protocol.align] = header.view(np.uint8)
        if fill is not None:
            fill(buffer)
        sample.assume_init().send()
        self._notifier.notify()

    def _hello(self, deadline: float, timeout: float) -> None:
        hello = self._header("hello")
        hello["arena_count"] = self.protocol.arenas
        hello["flags"] = self._flags
        # This connection's id, echoed by the server: an answer to an earlier connection of
        # this process (one the server took from a stale hello) is not ours.
        session = int.from_bytes(os.urandom(4), "little") or 1
        hello["session"] = session
        while True:
            # What is sent before the server subscribes is lost: repeat until answered.
            self._send(hello, self.protocol.align)
            answer = self._wait(time.monotonic() + 0.25, before_hello=True)
            if answer is not None and self._answers(answer, session):
                break
            if answer is not None:
                answer.delete()
            if time.monotonic() > deadline:
                raise ForageError(f"no simulator answered on run {self.run!r} within {timeout:.0f} s")
        buffer = self._buffer(answer)
        header = self.protocol.read_header(buffer)
        if int(header["magic"]) != self.protocol.magic:
            raise ProtocolMismatch(f"a message on run {self.run!r} is not a forage message (magic {int(header['magic']):#x})")
        if int(header["version"]) != self._version:
            raise ProtocolMismatch(
                f"the simulator speaks protocol version {int(header['version'])}, this client version {self._version}"
            )
        if int(header["kind"]) == self.protocol.kinds["rejected"]:
            reason = int(header["reason"])
            if reason == self.protocol.reject_reasons["arena_count"]:
                served = int(header["arena_count"]) * max(int(header["parts"]), 1)
                raise ProtocolMismatch(
                    f"the simulator serves {served} arenas, this env expects {self.protocol.arenas}"
                )
            raise ProtocolMismatch(f"the simulator refused the hello (reason {reason})")
        if int(header["parts"]) > 1:
            raise ProtocolMismatch(
                f"the simulator serves its arenas in {int(header['parts'])} parts (--split); "
                "the Python env speaks lock-step only (--split 1)"
            )
        self.server_pid = int(header["pid"])
        self._take(answer)

    def _answers(self, sample, session: int) -> bool:
        """Whether a message from the server answers connection `session` (a message too
        short or foreign to tell is taken, and refused below)."""
        buffer = self._buffer(sample)
        if len(buffer) < self.protocol.align:
            return True
        header = self.protocol.read_header(buffer)
        return int(header["magic"]) != self.protocol.magic or int(header["session"]) == session

    # Waiting --------------------------------------------------------------------------------

    def _simulator_alive(self, before_hello: bool = False) -> bool:
        if self._alive_check is not None:
            return self._alive_check()
        if before_hello or not self.server_pid:
            return True
        return _pid_alive(self.server_pid)

    def _wait(self, deadline: float | None, before_hello: bool = False):
        """The next step-service sample; None at `deadline`; raises if the simulator died."""
        last_check = time.monotonic()
        while True:
            sample = self._subscriber.receive()
            if sample is not None:
                return sample
            self._listener.timed_wait(_WAIT_SLICE)
            now = time.monotonic()
            if now - last_check >= _LIVENESS_EVERY:
                last_check = now
                if not self._simulator_alive(before_hello):
                    raise SimulatorGone(
                        f"the simulator of run {self.run!r} (pid {self.server_pid or '?'}) is gone"
                    )
            if deadline is not None and now >= deadline:
                return None

    def _buffer(self, sample) -> np.ndarray:
        payload = sample.payload()
        return _bytes_at(payload.as_ptr(), payload.len())

    def _take(self, sample) -> None:
        """Makes `sample` the current step (after checking it), releasing the previous one."""
        buffer = self._buffer(sample)
        if len(buffer) < self.protocol.align:
            raise ForageError(f"a {len(buffer)}-byte message on the step service")
        header = self.protocol.read_header(buffer)
        kind = int(header["kind"])
        if kind == self.protocol.kinds["goodbye"]:
            raise SimulatorGone(f"the simulator of run {self.run!r} (pid {int(header['pid'])}) shut down")
        if kind == self.protocol.kinds["rejected"]:
            raise ForageError(
                f"the simulator refused the actions (reason {int(header['reason'])}, detail {int(header['detail'])})"
            )
        if (
            kind != self.protocol.kinds["step"]
            or int(header["arena_count"]) != self.protocol.arenas
            or len(buffer) != self.protocol.step_len
        ):
            raise ProtocolMismatch(
                f"a message of kind {kind}, {int(header['arena_count'])} arenas, {len(buffer)} bytes; "
                f"expected a step of {self.protocol.arenas} arenas, {self.protocol.step_len} bytes"
            )
        if self._sample is not None:
            self._sample.delete()
        self._sample = sample
        self._step_buffer = buffer
        self.step_count = int(header["step"])
        self.final_frames = bool(int(header["flags"]) & self.protocol.flags["final_frames"])

    # The loop -------------------------------------------------------------------------------

    def section(self, name: str) -> np.ndarray:
        """Section `name` (`frames`, `rewards`, ...) of the current step, in place: valid
        until the next `step` or `close`."""
        return self.protocol.step_sections[name].view(self._step_buffer)

    def step(self, actions: np.ndarray) -> None:
        """Sends one action per arena (float32 `[arenas, 3]`, written straight into the
        loaned sample) and waits for the next step."""
        header = self._header("actions")
        header["arena_count"] = self.protocol.arenas
        header["step"] = self.step_count
        header["parts"] = 1
        slot = self.protocol.action_sections["actions"]

        def fill(buffer: np.ndarray) -> None:
            slot.view(buffer)[:] = actions.reshape(-1)

        self._send(header, self.protocol.action_len, fill)
        self._take(self._wait(None))

    def close(self) -> None:
        """Says goodbye (the simulator then serves its next client at once)."""
        if self._sample is not None:
            self._sample.delete()
            self._sample = None
        try:
            self._send(self._header("goodbye"), self.protocol.action_len)
        except Exception:
            pass
