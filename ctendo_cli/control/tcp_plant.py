"""The TCP plant: the loop against real arm/endoscope controllers over the ``ctendo-robot/1`` line protocol.

The protocol is specified in ``tcp_protocol.md`` beside this file. :class:`TcpPlant` is the
client (a :class:`~ctendo_cli.devices.Plant`); :class:`LoopbackRobotServer` is a
server that plays the robot on the loopback interface, for tests and for running the loop
against the simulated plant through the real link (``backend=`` any ``Plant``).
"""

from __future__ import annotations

import socket
import threading
import time
import zlib

import numpy as np

from ctendo_cli.devices import JointState

VERSION = "ctendo-robot/1"
MAX_LINE = 1024


class ProtocolError(Exception):
    """An invalid message (bad checksum, verb, token count or number)."""


def encode(text: str) -> bytes:
    """A line with its ` *CRC32` suffix and newline."""
    return f"{text} *{zlib.crc32(text.encode('ascii')) & 0xFFFFFFFF:08X}\n".encode("ascii")


def decode(line: bytes) -> list[str]:
    """Tokens of one received line; raises :class:`ProtocolError` if malformed or corrupt."""
    if len(line) > MAX_LINE:
        raise ProtocolError("line too long")
    try:
        text = line.decode("ascii").rstrip("\r\n")
    except UnicodeDecodeError:
        raise ProtocolError("not ASCII") from None
    body, sep, crc = text.rpartition(" *")
    if not sep or len(crc) != 8:
        raise ProtocolError("missing checksum")
    try:
        want = int(crc, 16)
    except ValueError:
        raise ProtocolError("bad checksum field") from None
    if zlib.crc32(body.encode("ascii")) & 0xFFFFFFFF != want:
        raise ProtocolError("checksum mismatch")
    tokens = body.split(" ")
    if not tokens or any(t == "" for t in tokens):
        raise ProtocolError("empty field")
    return tokens


def _floats(tokens: list[str]) -> np.ndarray:
    try:
        v = np.array([float(t) for t in tokens])
    except ValueError:
        raise ProtocolError("not a number") from None
    if not np.all(np.isfinite(v)):
        raise ProtocolError("non-finite number")
    return v


def _int(token: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise ProtocolError("bad sequence number") from None


def _fmt(v: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in v)


class _LineSocket:
    """Line-buffered reads from a socket with a timeout."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.buf = b""

    def readline(self, timeout_s: float | None) -> bytes | None:
        """One line (with newline), or None on timeout; raises ConnectionError on close."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while b"\n" not in self.buf:
            if len(self.buf) > MAX_LINE:
                raise ProtocolError("line too long")
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.sock.settimeout(left)
            else:
                self.sock.settimeout(None)
            try:
                chunk = self.sock.recv(4096)
            except socket.timeout:
                return None
            if not chunk:
                raise ConnectionError("connection closed")
            self.buf += chunk
        line, _, self.buf = self.buf.partition(b"\n")
        return line + b"\n"

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)


# ----------------------------------------------------------------------------- client
class LinkError(Exception):
    """The robot could not be reached or did not greet as the protocol says (before any motion)."""


class TcpPlant:
    """Client end of the link (implements :class:`~ctendo_cli.devices.Plant`).

    States: *closed* -> :meth:`connect` (TCP connect within ``connect_timeout_s`` and the
    HELLO/WELCOME handshake; :class:`LinkError` with the cause otherwise) -> *connected* ->
    :meth:`start` (START, the first STATE) -> *running* (:meth:`step` per tick) -> *stopped*.
    Every stop in *running* - the link closed, no reply within ``timeout_s`` (silence past
    the watchdog), a bad checksum or malformed reply, a non-finite joint state or one outside
    ``[q_min - tol, q_max + tol]``, the robot's ERR/WATCHDOG/FAULT - sends STOP where the link
    still allows, closes the link, and returns a not-ok state whose message is the reason
    (kept in :attr:`failed`); the loop ends the run there with that reason.

    Parameters
    ----------
    host, port
        Server address (loopback by default).
    n_joints
    timeout_s
        Reply deadline per message; a late or invalid reply stops the robot.
    q_min, q_max : (n,) rad, optional
        Joint limits; a reported state beyond them by more than ``limit_tol`` stops the run.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 30110, *, n_joints: int = 11,
                 timeout_s: float = 0.2, connect_timeout_s: float = 2.0,
                 q_min=None, q_max=None, limit_tol: float = 0.05):
        self.host, self.port = host, int(port)
        self.n = int(n_joints)
        self.timeout_s = float(timeout_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.q_min = None if q_min is None else np.asarray(q_min, dtype=float)
        self.q_max = None if q_max is None else np.asarray(q_max, dtype=float)
        self.limit_tol = float(limit_tol)
        self._sock: _LineSocket | None = None
        self._seq = 0
        self._last = JointState(0.0, np.zeros(self.n))
        self.failed: str = ""
        self.stop_sent = False

    @property
    def address(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def connect(self) -> None:
        """Open the link and shake hands; :class:`LinkError` naming the cause otherwise."""
        if self._sock is not None:
            return
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except socket.timeout:
            raise LinkError(f"no connection to {self.address} within {self.connect_timeout_s:g} s "
                            "(connect timeout)") from None
        except OSError as exc:
            raise LinkError(f"cannot connect to {self.address}: {exc.strerror or exc}") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = _LineSocket(sock)
        try:
            tok = self._request(f"HELLO {VERSION} {self.n}")
            if tok[:3] != ["WELCOME", VERSION, str(self.n)]:
                raise ProtocolError(f"unexpected greeting {' '.join(tok)!r}")
        except (OSError, ProtocolError, TimeoutError, ConnectionError) as exc:
            self._close()
            raise LinkError(f"{self.address} did not answer HELLO as {VERSION} "
                            f"({type(exc).__name__}: {exc})") from None

    def _fail(self, why: str) -> JointState:
        self.failed = why
        self.stop()
        return JointState(self._last.t_s, self._last.q.copy(), False, why)

    def _request(self, text: str) -> list[str]:
        assert self._sock is not None
        self._sock.send(encode(text))
        line = self._sock.readline(self.timeout_s)
        if line is None:
            raise TimeoutError(f"no reply within {self.timeout_s} s")
        return decode(line)

    def _state(self, tokens: list[str], seq: int) -> JointState:
        if tokens[0] == "ERR":
            raise ProtocolError(f"robot rejected the command: {' '.join(tokens[2:])}")
        if tokens[0] != "STATE" or len(tokens) != 4 + self.n:
            raise ProtocolError(f"unexpected reply {tokens[0]!r} ({len(tokens)} fields)")
        if _int(tokens[1]) != seq:
            raise ProtocolError(f"reply for seq {tokens[1]}, expected {seq}")
        t = float(_floats(tokens[2:3])[0])
        flag = tokens[3]
        if flag not in ("OK", "WATCHDOG", "FAULT"):
            raise ProtocolError(f"unknown flag {flag!r}")
        q = _floats(tokens[4:])
        if self.q_min is not None and self.q_max is not None and (
                np.any(q < self.q_min - self.limit_tol) or np.any(q > self.q_max + self.limit_tol)):
            j = int(np.argmax((q < self.q_min - self.limit_tol) | (q > self.q_max + self.limit_tol)))
            raise ProtocolError(f"joint {j + 1} state {q[j]:.4f} rad is outside its limits")
        st = JointState(t, q, flag == "OK", "" if flag == "OK" else f"robot reports {flag}")
        self._last = st
        return st

    def start(self, q0: np.ndarray) -> JointState:
        self._last = JointState(0.0, np.asarray(q0, dtype=float).copy())
        try:
            self.connect()
        except LinkError as exc:
            return self._fail(str(exc))
        try:
            self._seq += 1
            return self._state(self._request(f"START {self._seq} {_fmt(q0)}"), self._seq)
        except (OSError, ProtocolError, TimeoutError, ConnectionError) as exc:
            return self._fail(f"{type(exc).__name__}: {exc}")

    def step(self, q_dot: np.ndarray, dt_s: float) -> JointState:
        if self._sock is None:
            return JointState(self._last.t_s, self._last.q.copy(), False, self.failed or "not connected")
        try:
            self._seq += 1
            return self._state(self._request(f"CMD {self._seq} {dt_s!r} {_fmt(q_dot)}"), self._seq)
        except (OSError, ProtocolError, TimeoutError, ConnectionError) as exc:
            return self._fail(f"{type(exc).__name__}: {exc}")

    def stop(self) -> None:
        """Send STOP (where the link still takes it) and close the link."""
        if self._sock is None:
            return
        try:
            self._seq += 1
            self._sock.send(encode(f"STOP {self._seq}"))
            self.stop_sent = True
            self._sock.readline(self.timeout_s)
        except (OSError, ProtocolError, ConnectionError):
            pass
        finally:
            self._close()

    def _close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.sock.close()
            except OSError:
                pass
            self._sock = None


# ----------------------------------------------------------------------------- server
class LoopbackRobotServer:
    """A robot on the other end of the link, for tests: validates, integrates, watches.

    Parameters
    ----------
    q_min, q_max, qd_max : (n,)
        Limits the server enforces (a violating command is rejected and stops the robot).
    host, port
        Bind address; port 0 picks a free one (see :attr:`address`).
    watchdog_s
        Stop the robot when no valid command arrives for this long after ``START``.
    backend
        Optional :class:`~ctendo_cli.devices.Plant` that executes the commands
        (e.g. the simulated plant); default: ideal integration ``q += qd dt``.
    """

    def __init__(self, q_min, q_max, qd_max, *, host: str = "127.0.0.1", port: int = 0,
                 watchdog_s: float = 0.25, backend=None):
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.qd_max = np.asarray(qd_max, dtype=float)
        self.n = len(self.q_min)
        self.watchdog_s = float(watchdog_s)
        self.backend = backend
        self._srv = socket.create_server((host, port))
        self._srv.settimeout(0.05)
        self.address = self._srv.getsockname()[:2]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self.q = np.zeros(self.n)
        self.t_s = 0.0
        self.flag = "OK"
        self.armed = False
        self.log: list[str] = []  # events: "watchdog", "err:<reason>", "stop"

    def __enter__(self) -> "LoopbackRobotServer":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._srv.close()

    # -- one connection at a time
    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._srv.accept()
            except (socket.timeout, OSError):
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                self._session(_LineSocket(conn))
            except (ConnectionError, OSError):
                pass
            finally:
                self._halt("disconnect")
                conn.close()

    def _halt(self, why: str) -> None:
        """Stop the robot: no further motion until the next START (the ideal robot just stops)."""
        if self.armed:
            self.log.append(why)
        self.armed = False

    def _reply_state(self, s: _LineSocket, seq: int) -> None:
        s.send(encode(f"STATE {seq} {self.t_s!r} {self.flag} {_fmt(self.q)}"))

    def _session(self, s: _LineSocket) -> None:
        last_seq = 0
        last_cmd = time.monotonic()
        hello = False
        while not self._stop.is_set():
            line = s.readline(0.01)
            if line is None:
                if self.armed and time.monotonic() - last_cmd > self.watchdog_s:
                    self.flag = "WATCHDOG"
                    self._halt("watchdog")
                continue
            try:
                tok = decode(line)
                verb = tok[0]
                if verb == "HELLO":
                    if tok[1:] != [VERSION, str(self.n)]:
                        raise ProtocolError("version or joint count mismatch")
                    hello = True
                    s.send(encode(f"WELCOME {VERSION} {self.n}"))
                    continue
                if not hello:
                    raise ProtocolError("HELLO first")
                seq = _int(tok[1]) if len(tok) > 1 else 0
                if seq <= last_seq:
                    raise ProtocolError("sequence number not increasing")
                last_seq = seq
                if verb == "START":
                    if len(tok) != 2 + self.n:
                        raise ProtocolError("START needs n joint values")
                    q0 = _floats(tok[2:])
                    if np.any(q0 < self.q_min) or np.any(q0 > self.q_max):
                        raise ProtocolError("start outside the joint limits")
                    if self.backend is not None:
                        st = self.backend.start(q0)
                        self.q, self.t_s = np.asarray(st.q, float), float(st.t_s)
                    else:
                        self.q, self.t_s = q0.copy(), 0.0
                    self.flag, self.armed = "OK", True
                    last_cmd = time.monotonic()
                    self._reply_state(s, seq)
                elif verb == "CMD":
                    if len(tok) != 3 + self.n:
                        raise ProtocolError("CMD needs dt and n joint velocities")
                    v = _floats(tok[2:])
                    dt, qd = float(v[0]), v[1:]
                    if self.flag != "OK" or not self.armed:
                        self._reply_state(s, seq)  # latched: not executed
                        continue
                    if not 0.0 < dt <= 0.1:
                        raise ProtocolError("dt out of range")
                    if np.any(np.abs(qd) > self.qd_max * (1 + 1e-9)):
                        raise ProtocolError("velocity limit exceeded")
                    if self.backend is not None:
                        st = self.backend.step(qd, dt)
                        q_new, t_new = np.asarray(st.q, float), float(st.t_s)
                    else:
                        q_new, t_new = self.q + qd * dt, self.t_s + dt
                    if np.any(q_new < self.q_min - 1e-9) or np.any(q_new > self.q_max + 1e-9):
                        self.flag = "FAULT"
                        self._halt("err:joint_limit")
                        raise ProtocolError("joint limit reached")
                    self.q, self.t_s = q_new, t_new
                    last_cmd = time.monotonic()
                    self._reply_state(s, seq)
                elif verb == "STOP":
                    self._halt("stop")
                    s.send(encode(f"STOPPED {seq}"))
                else:
                    raise ProtocolError(f"unknown verb {verb}")
            except ProtocolError as exc:
                reason = str(exc).replace(" ", "_")
                if self.armed:
                    self.flag = "FAULT"
                self._halt(f"err:{reason}")
                seq_txt = "0"
                try:
                    seq_txt = str(int(line.split(b" ")[1]))
                except (IndexError, ValueError):
                    pass
                s.send(encode(f"ERR {seq_txt} {reason}"))  # keep serving; the client stops
