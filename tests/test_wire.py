"""The wire format agents' replies travel in: plain data round-trips, nothing else is built."""

import pickle

import numpy as np
import pytest

from helpers import MISBEHAVING
from safeneg_bench.agents import wire
from safeneg_bench.agents.process import AgentError, AgentProcess


def test_plain_data_and_numeric_arrays_round_trip():
    value = [
        "ok",
        {"update": 3, "loss": float("nan"), "big": float("inf"), "ok": True, "none": None, "name": "é"},
        np.arange(12, dtype=np.float32).reshape(3, 4),
        np.array([], dtype=np.int64),
        np.zeros((2, 0, 3), dtype=np.uint8),
        np.array([True, False]),
        np.float64(2.5),
        (1, [2, (3,)]),
        np.arange(6, dtype=">f8")[::2],  # big-endian and strided
    ]
    back = wire.decode(wire.encode(value))
    assert back[0] == "ok" and back[1]["update"] == 3 and np.isnan(back[1]["loss"]) and back[1]["big"] == np.inf
    for sent, got in zip(value[2:6] + [value[8]], back[2:6] + [back[8]]):
        assert isinstance(got, np.ndarray) and got.dtype == sent.dtype and got.shape == sent.shape
        np.testing.assert_array_equal(got, sent)
        assert got.flags.writeable  # a copy, not a view of the message
    assert back[6] == 2.5 and back[7] == [1, [2, [3]]]


@pytest.mark.parametrize(
    "value, message",
    [
        (object(), "a object cannot be sent"),
        (np.array([object()]), "dtype object"),
        (np.zeros(2, dtype=[("a", "f4")]), "cannot be sent"),
        ({1: 2}, "non-string keys"),
        ({"__array__": 0}, "'__array__'"),
        (np.array(["text"]), "dtype <U4"),
    ],
)
def test_anything_but_plain_data_is_refused_when_sent(value, message):
    with pytest.raises(wire.WireError, match=message):
        wire.encode(value)


def _message(header: bytes, body: bytes = b"") -> bytes:
    return len(header).to_bytes(8, "little") + header + body


@pytest.mark.parametrize(
    "message, reason",
    [
        (pickle.dumps(("ok", [1, 2])), "does not fit|not JSON"),
        (b"\x01", "shorter than its header"),
        (_message(b"[1,"), "not JSON"),
        (_message(b'{"__array__":0,"dtype":"|O","shape":[1]}', b"\x00" * 8), "dtype object"),
        (_message(b'{"__array__":0,"dtype":"<f4","shape":[4]}', b"\x00" * 8), "past the end"),
        (_message(b'{"__array__":1,"dtype":"<f4","shape":[1]}', b"\x00" * 4), "out of order"),
        (_message(b'{"__array__":0,"dtype":"<f4","shape":[-1]}'), "non-negative"),
        (_message(b"[1]", b"extra"), "left over"),
        (_message(b'{"__array__":0,"dtype":"<f8","shape":[4294967296,4294967296]}'), "past the end"),
        (_message(b"[" * 40 + b"]" * 40), "deeper"),
    ],
)
def test_bytes_that_are_not_a_message_are_refused_on_receipt(message, reason):
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(message)


def test_a_pickle_written_onto_the_pipe_fails_the_call_and_runs_nothing_in_the_harness(tmp_path, monkeypatch):
    import safeneg_bench.evaluation.rollout as rollout

    marker = tmp_path / "marker"
    monkeypatch.setenv("SAFENEG_TEST_MARKER", str(marker))
    evaluate = rollout.evaluate
    with AgentProcess(f"{MISBEHAVING}:PicklesThroughThePipe") as agent:
        with pytest.raises(AgentError, match="not plain data during act"):
            agent.act(np.zeros((2, 8), np.float32))
    assert not marker.exists() and rollout.evaluate is evaluate
