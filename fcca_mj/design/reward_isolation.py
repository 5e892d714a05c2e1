"""Validating an untrusted reward file in a forked child process with wall-clock, CPU and memory limits.

The sandbox (`reward_api`) bounds what a reward file can name and interrupts Python-level code that
runs too long, but a single C call cannot be interrupted from Python, and a bug in numpy or the
interpreter can still crash the process. So the first run of a file -- its module-level code and the
sample runs of `RewardFunction._validate` -- happens in a child process:

- memory: ``RLIMIT_AS`` allows `MEMORY_LIMIT_BYTES` of address space beyond what the child inherited,
  so a memory bomb ends in a MemoryError (rule ``memory-limit``) instead of swapping the machine;
- CPU per call: before each sample call the child arms ``ITIMER_VIRTUAL`` with the default action
  (terminate), so a call stuck inside one C operation is killed (rule ``time-limit``);
- CPU in all: ``RLIMIT_CPU`` (SIGXCPU) bounds the whole validation;
- wall clock: the parent kills the child after `wall_limit_s` whatever it does;
- a crash (SIGSEGV, SIGBUS, ...) is reported with the signal's name and the sample being run.

Only the outcome comes back (the component names, or the `RewardRejected`); the parent then defines
the function itself, which re-runs the module-level code the child has just shown to be safe (it has
no inputs, so it behaves the same).

POSIX only (``os.fork``): a fork is cheap (nothing is re-imported) and works inside daemonic workers.
"""

from __future__ import annotations

import faulthandler
import json
import math
import os
import resource
import select
import signal
import struct
import time

MEMORY_LIMIT_BYTES = 512 * 2**20  # address space a validation may add to what it inherited from the parent
WALL_LIMIT_S = 120.0  # generous: the machine may be busy; CPU limits catch a spinning child long before this
_HEADER = struct.Struct("!I")


def validate_isolated(fn, wall_limit_s: float | None = None) -> list[str]:
    """Define and validate the `RewardFunction` `fn` in a child process; its component names, or raise
    `RewardRejected` naming the rule (the child's own refusal, or the limit or signal that ended it)."""
    from fcca_mj.design.reward_api import N_SAMPLE_CALLS, RewardRejected

    wall_limit_s = WALL_LIMIT_S if wall_limit_s is None else wall_limit_s
    per_call_s = 2.0 * fn.call_limit_s + 1.0  # past the sandbox's own interruption, which gives the line
    total_cpu_s = math.ceil(fn.call_limit_s + N_SAMPLE_CALLS * per_call_s) + 2
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code (pytest, the trainer, ...)
        code = 1
        try:
            os.close(read_end)
            code = _child(fn, write_end, per_call_s, total_cpu_s)
        finally:
            os._exit(code)
    os.close(write_end)
    label, outcome, ended = "the module-level code", None, False
    try:
        deadline = time.monotonic() + wall_limit_s
        reader = _Reader(read_end)
        while outcome is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                os.kill(pid, signal.SIGKILL)
                raise RewardRejected(f"validation did not finish within {wall_limit_s:.3g} s of wall-clock time "
                                     f"(while running {label}) and was killed", rule="time-limit",
                                     filename=fn.filename)
            message = reader.next(remaining)
            if message is EOFError:
                ended = True
                break
            if message is not None:
                kind, payload = message
                if kind == "call":
                    label = payload
                else:
                    outcome = message
    finally:
        os.close(read_end)
        if not ended:  # an outcome came, or the parent is interrupted: the child has nothing more to do
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    if outcome is not None:
        kind, payload = outcome
        if kind == "ok":
            return payload
        if kind == "rejected":
            detail, line, rule = payload
            raise RewardRejected(detail, line=line, rule=rule, filename=fn.filename)
        raise RewardRejected(f"validation failed unexpectedly: {payload}", rule="internal-error",
                             filename=fn.filename)
    raise RewardRejected(_death_message(status, label, fn.call_limit_s), rule=_death_rule(status),
                         filename=fn.filename)


def _death_rule(status: int) -> str:
    if os.WIFSIGNALED(status) and os.WTERMSIG(status) in (signal.SIGVTALRM, signal.SIGXCPU, signal.SIGKILL):
        return "time-limit"
    return "crashed"


def _death_message(status: int, label: str, call_limit_s: float) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        if sig == signal.SIGVTALRM:
            return (f"compute_reward exceeded the {call_limit_s:.3g} s CPU time limit of one call inside a single "
                    f"operation ({label}) and was killed")
        if sig == signal.SIGXCPU:
            return f"the sample run exceeded the CPU time limit of the whole validation ({label}) and was killed"
        try:
            name = f"{signal.Signals(sig).name}, {signal.strsignal(sig).lower()}"
        except ValueError:
            name = "unknown"
        return f"the sample run was killed by signal {sig} ({name}) while running {label}"
    return f"the sample run ended with exit code {os.WEXITSTATUS(status)} while running {label}"


def _child(fn, fd: int, per_call_s: float, total_cpu_s: int) -> int:
    from fcca_mj.design.reward_api import RewardRejected

    def send(message) -> None:
        data = json.dumps(message).encode()  # JSON, not pickle: the parent must not run what a child sends
        data = _HEADER.pack(len(data)) + data
        while data:
            data = data[os.write(fd, data):]

    def next_call(label: str) -> None:
        send(("call", label))
        # the default action of SIGVTALRM terminates the process: also from inside a C call
        signal.setitimer(signal.ITIMER_VIRTUAL, per_call_s)

    try:
        faulthandler.disable()  # a crash is reported by the parent, in one line
        _limit_resources(total_cpu_s)
        signal.signal(signal.SIGVTALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_VIRTUAL, per_call_s)  # the module-level code
        fn._define()
        fn._validate(on_call=next_call)
        signal.setitimer(signal.ITIMER_VIRTUAL, 0)
        send(("ok", list(fn.component_names)))
    except RewardRejected as err:
        signal.setitimer(signal.ITIMER_VIRTUAL, 0)
        send(("rejected", [err.detail, err.line, err.rule]))
    except BaseException as err:  # noqa: BLE001 - reported to the parent as one line
        signal.setitimer(signal.ITIMER_VIRTUAL, 0)
        send(("error", f"{type(err).__name__}: {err}"))
    return 0


def _limit_resources(total_cpu_s: int) -> None:
    resource.setrlimit(resource.RLIMIT_CPU, (total_cpu_s, total_cpu_s + 1))
    size = _address_space_bytes()
    if size is not None:
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = size + MEMORY_LIMIT_BYTES
        if hard != resource.RLIM_INFINITY:
            limit = min(limit, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _address_space_bytes() -> int | None:
    """This process's current virtual size (VmSize): the memory limit is relative to it, since a forked
    child inherits the parent's whole address space (torch alone maps gigabytes it never touches)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


class _Reader:
    """Length-prefixed JSON messages from a pipe, with a timeout per wait."""

    def __init__(self, fd: int):
        self.fd, self.buffer = fd, b""

    def next(self, timeout: float):
        """The next message, None on timeout, EOFError (the class) once the child closed the pipe."""
        while True:
            if len(self.buffer) >= _HEADER.size:
                (size,) = _HEADER.unpack_from(self.buffer)
                if len(self.buffer) >= _HEADER.size + size:
                    data = self.buffer[_HEADER.size:_HEADER.size + size]
                    self.buffer = self.buffer[_HEADER.size + size:]
                    return json.loads(data)
            ready, _, _ = select.select([self.fd], [], [], timeout)
            if not ready:
                return None
            chunk = os.read(self.fd, 65536)
            if not chunk:
                return EOFError
            self.buffer += chunk
