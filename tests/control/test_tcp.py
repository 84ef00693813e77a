"""The ctendo-robot/1 line protocol: round trip, validation, server watchdog, client timeout."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from ctendo_cli.control.tcp_plant import LoopbackRobotServer, ProtocolError, TcpPlant, decode, encode

N = 11
QMIN, QMAX, QDMAX = np.full(N, -2.0), np.full(N, 2.0), np.full(N, 1.0)


def test_encode_decode_and_corruption():
    line = encode("CMD 3 0.01 " + " ".join(["0.5"] * N))
    assert decode(line)[:3] == ["CMD", "3", "0.01"]
    bad = line.replace(b"0.5", b"0.6", 1)
    with pytest.raises(ProtocolError, match="checksum"):
        decode(bad)
    with pytest.raises(ProtocolError, match="missing checksum"):
        decode(b"CMD 3 0.01\n")


def test_round_trip_integrates_commands():
    with LoopbackRobotServer(QMIN, QMAX, QDMAX) as srv:
        plant = TcpPlant(*srv.address, n_joints=N, timeout_s=1.0)
        q0 = np.linspace(-0.5, 0.5, N)
        st = plant.start(q0)
        assert st.ok and np.allclose(st.q, q0) and st.t_s == 0.0
        qd = np.full(N, 0.1)
        for _ in range(10):
            st = plant.step(qd, 0.01)
        assert st.ok and np.allclose(st.q, q0 + 0.01, atol=1e-12) and abs(st.t_s - 0.1) < 1e-12
        plant.stop()
        assert "stop" in srv.log


def test_server_rejects_invalid_commands_and_stops():
    with LoopbackRobotServer(QMIN, QMAX, QDMAX) as srv:
        plant = TcpPlant(*srv.address, n_joints=N, timeout_s=1.0)
        assert plant.start(np.zeros(N)).ok
        st = plant.step(np.full(N, 5.0), 0.01)  # above qd_max
        assert not st.ok and "velocity_limit" in st.message
        assert any(e.startswith("err:velocity") for e in srv.log)
        # after a failure the client is closed: further steps do not move anything
        assert not plant.step(np.zeros(N), 0.01).ok


def test_server_refuses_malformed_lines():
    with LoopbackRobotServer(QMIN, QMAX, QDMAX) as srv:
        s = socket.create_connection(srv.address, timeout=1.0)
        f = s.makefile("rb")
        s.sendall(encode(f"HELLO ctendo-robot/1 {N}"))
        assert decode(f.readline())[0] == "WELCOME"
        s.sendall(encode(f"START 1 {' '.join(['0.0'] * N)}"))
        assert decode(f.readline())[0] == "STATE"
        for text in (f"CMD 2 0.01 {' '.join(['nan'] * N)}",       # non-finite
                     "CMD 3 0.01 0.0",                              # too few values
                     f"CMD 3 0.5 {' '.join(['0.0'] * N)}",          # dt out of range
                     f"CMD 1 0.01 {' '.join(['0.0'] * N)}"):        # seq not increasing
            s.sendall(encode(text))
            tok = decode(f.readline())
            assert tok[0] == "ERR", text
        s.sendall(b"CMD 9 garbage *00000000\n")
        assert decode(f.readline())[0] == "ERR"
        s.close()


def test_watchdog_stops_the_robot_when_commands_stop():
    with LoopbackRobotServer(QMIN, QMAX, QDMAX, watchdog_s=0.1) as srv:
        plant = TcpPlant(*srv.address, n_joints=N, timeout_s=1.0)
        assert plant.start(np.zeros(N)).ok
        assert plant.step(np.full(N, 0.2), 0.01).ok
        time.sleep(0.3)  # the controller stalls
        st = plant.step(np.full(N, 0.2), 0.01)
        assert not st.ok and "WATCHDOG" in st.message
        assert "watchdog" in srv.log
        assert np.allclose(srv.q, 0.002)  # the stalled command was not executed


def test_client_times_out_on_a_silent_server():
    srv = socket.create_server(("127.0.0.1", 0))
    conns = []
    t = threading.Thread(target=lambda: conns.append(srv.accept()), daemon=True)
    t.start()
    plant = TcpPlant(*srv.getsockname()[:2], n_joints=N, timeout_s=0.1)
    t0 = time.monotonic()
    st = plant.start(np.zeros(N))
    assert not st.ok and "TimeoutError" in st.message
    assert time.monotonic() - t0 < 1.0
    srv.close()


def test_connection_refused_is_a_stopped_state():
    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    st = TcpPlant("127.0.0.1", port, n_joints=N, connect_timeout_s=0.5).start(np.zeros(N))
    assert not st.ok
