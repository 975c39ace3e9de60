"""wait_readable: busy-poll window then select, on real UDP sockets."""
import multiprocessing as mp
import socket

import pytest

from rossgc_mav.links.polling import default_spin_s, wait_readable


@pytest.fixture
def pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rx, tx
    rx.close()
    tx.close()


@pytest.mark.parametrize("spin_s", [0.0, 0.05])
def test_queued_datagram_is_found_with_or_without_spin(pair, spin_s):
    rx, tx = pair
    tx.sendto(b"x", rx.getsockname())
    assert wait_readable([rx], 1.0, spin_s) == [rx]
    assert rx.recv(16) == b"x"


@pytest.mark.parametrize("spin_s", [0.0, 0.01, 1.0])
def test_nothing_queued_is_empty_after_the_timeout(pair, spin_s):
    rx, _ = pair
    assert wait_readable([rx], 0.02, spin_s) == []


def _send_later(addr, delay_s):
    import time

    time.sleep(delay_s)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.sendto(b"late", addr)
    s.close()


@pytest.mark.parametrize("spin_s", [0.002, 2.0])
def test_datagram_from_another_process_arriving_during_or_after_the_spin(pair, spin_s):
    rx, _ = pair
    p = mp.get_context("fork").Process(target=_send_later, args=(rx.getsockname(), 0.05))
    p.start()
    try:
        assert wait_readable([rx], 5.0, spin_s) == [rx]
        assert rx.recv(16) == b"late"
    finally:
        p.join(5)


def test_closed_socket_gives_empty(pair):
    rx, _ = pair
    rx.close()
    assert wait_readable([rx], 0.01, 0.01) == []


def test_default_spin_only_in_lockstep_and_explicit_value_wins():
    assert default_spin_s(False) == 0.0
    assert default_spin_s(True, 0.0) == 0.0
    assert default_spin_s(False, 500.0) == pytest.approx(5e-4)
    assert default_spin_s(True, -3.0) == 0.0
    assert default_spin_s(True) in (0.0, 2e-3)
