"""`run-control --plant tcp` against a loopback robot that misbehaves: every failure is exit 1
with its cause, STOP is sent where the link allows, and a run record of the ticks so far is
written (non-finite figures as null)."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

from ctendo_cli.cli.main import main
from ctendo_cli.control.tcp_plant import LoopbackRobotServer, _fmt, encode
from ctendo_cli.kinematics.system import load_system

GOOD_TICKS = 40


class FaultyServer(LoopbackRobotServer):
    """The loopback robot, which after ``GOOD_TICKS`` commands goes ``silent``, ``close``s the
    link, sends a ``checksum``-corrupt state, one with ``nan`` joints or one out of ``range``."""

    def __init__(self, mode: str, **kw):
        m = load_system()
        super().__init__(m.q_min, m.q_max, m.qd_max * 10, **kw)
        self.mode = mode
        self.n_states = 0
        self.lines: list[str] = []

    def _reply_state(self, s, seq):
        self.n_states += 1
        if self.n_states <= GOOD_TICKS + 1:  # START's state, then the good commands
            return super()._reply_state(s, seq)
        if self.mode == "silent":
            return
        if self.mode == "close":
            s.sock.shutdown(socket.SHUT_RDWR)
            raise ConnectionError("closed by the test")
        if self.mode == "checksum":
            line = encode(f"STATE {seq} {self.t_s!r} OK {_fmt(self.q)}")
            return s.send(line.replace(b"OK", b"OJ"))
        if self.mode in ("nan", "range"):
            q = self.q.copy()
            q[3] = np.nan if self.mode == "nan" else 10.0
            body = f"STATE {seq} {self.t_s!r} OK " + " ".join(repr(float(x)) for x in q)
            return s.send(encode(body))
        raise AssertionError(self.mode)

    def _halt(self, why):
        self.lines.append(why)
        super()._halt(why)


def _run(case, port, out, capsys):
    code = main(["run-control", "--path", str(case.path), "--cavity", str(case.cavity),
                 "--frames", str(case.frames), "--feedback", "kinematic", "--plant", "tcp",
                 "--port", str(port), "--max-time", "5", "--out-dir", str(out)])
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("mode, cause", [("silent", "no reply"), ("close", "closed"),
                                         ("checksum", "checksum"), ("nan", "non-finite"),
                                         ("range", "outside its limits")])
def test_link_failure_mid_run(mode, cause, case, tmp_path, capsys):
    with FaultyServer(mode, watchdog_s=5.0) as srv:
        code, err = _run(case, srv.address[1], tmp_path / "run", capsys)
    assert code == 1
    assert len(err) == 1 and cause in err[0] and "robot link" in err[0], err
    doc = json.loads((tmp_path / "run" / "run.json").read_text())  # strict JSON: no NaN
    assert doc["link"]["failure"] and cause in doc["link"]["failure"]
    assert doc["ticks"] >= GOOD_TICKS - 1
    with np.load(tmp_path / "run" / "run.npz") as z:
        assert len(z["t_s"]) == doc["ticks"]
    if mode != "close":  # STOP went out on a link that still took it
        assert doc["link"]["stop_sent"] and "stop" in srv.lines
        assert "STOP sent" in err[0]


def test_nothing_listening_is_exit_1_with_the_cause(case, tmp_path, capsys):
    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    code, err = _run(case, port, tmp_path / "run", capsys)
    assert code == 1 and len(err) == 1
    assert "cannot connect" in err[0] and str(port) in err[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("greeting", [b"garbage\n", b""])
def test_server_that_does_not_greet(greeting, case, tmp_path, capsys):
    """A server sending garbage, or nothing at all, fails the handshake: exit 1, the cause."""
    srv = socket.create_server(("127.0.0.1", 0))
    conns = []

    def serve():
        c, _ = srv.accept()
        conns.append(c)
        if greeting:
            c.sendall(greeting)
    t = threading.Thread(target=serve, daemon=True)
    t.start()
    code, err = _run(case, srv.getsockname()[1], tmp_path / "run", capsys)
    srv.close()
    assert code == 1 and len(err) == 1
    assert "did not answer HELLO" in err[0]
    assert ("checksum" in err[0]) if greeting else ("no reply" in err[0])
    assert not (tmp_path / "run").exists()
