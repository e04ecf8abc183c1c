"""The radio bridge's pure parts (patrol.runtime.radio): framing, the replay window, the
routes, the radio keys of the profile. Every refusal a receiver makes is pinned here on a
datagram built for it; tests/test_netfaults.py sends the same at a running bridge."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given

from patrol import wire
from patrol.errors import UserError
from patrol.runtime import secure
from patrol.runtime.radio import channel, frame, keys, routes
from patrol.runtime.radio.window import MAX_SKEW_US, SPAN_US, ReplayWindow
from patrol.runtime.secure import profile
from tests import strategies

NOW = 1_800_000_000_000_000  # [us] a wall clock
POSE = wire.pose_key("uav1")


def pair(uav: str = "uav1") -> tuple[keys.RadioKey, channel.Sender, channel.Receiver]:
    """uav's key, the UAV side's sender and the ground side's receiver."""
    k = keys.new(uav)
    return k, channel.Sender(k, routes.UAV, 1), channel.Receiver(k, routes.GROUND)


def test_a_sealed_sample_arrives_once_with_its_key_and_payload() -> None:
    _, tx, rx = pair()
    d = tx.seal(POSE, b'{"x": 1}', NOW)
    got = rx.take(d, NOW + 200_000)
    assert isinstance(got, channel.Sample) and (got.key_expr, got.payload) == (POSE, b'{"x": 1}')
    again = rx.take(d, NOW + 300_000)
    assert isinstance(again, channel.Refused) and again.reason == channel.REPLAY
    assert rx.delivered == 1 and rx.refused == {channel.REPLAY: 1}


def test_every_byte_is_authenticated() -> None:
    """Flip any one byte of the header or the sealed part: refused (by the first check it
    fails: a flipped sequence byte may already fall outside the window), and the window
    did not move (the genuine datagram is still taken afterwards)."""
    _, tx, rx = pair()
    d = tx.seal(POSE, b"{}", NOW)
    for i in range(len(d)):
        bad = bytearray(d)
        bad[i] ^= 0x01
        got = rx.take(bytes(bad), NOW)
        assert isinstance(got, channel.Refused), i
        assert got.reason in (
            channel.FORGED,
            channel.BAD_FRAME,
            channel.OTHER_KEY,
            channel.WRONG_WAY,
            channel.REPLAY,
        ), (i, got)
    assert isinstance(rx.take(d, NOW), channel.Sample)


def test_another_uavs_key_cannot_seal_for_this_uav() -> None:
    """A team member holds its own radio key only: sealed with it, a datagram names its own
    key id (refused: not this UAV's) or, lying, this UAV's id (refused: forged)."""
    _, _, rx = pair("uav1")
    k2 = keys.new("uav2")
    honest = channel.Sender(k2, routes.UAV, 2).seal(POSE, b"{}", NOW)
    got = rx.take(honest, NOW)
    assert isinstance(got, channel.Refused) and got.reason == channel.OTHER_KEY
    liar = channel.Sender(keys.RadioKey("uav2", rx.key.key_id, k2.key), routes.UAV, 2)
    got = rx.take(liar.seal(POSE, b"{}", NOW), NOW)
    assert isinstance(got, channel.Refused) and got.reason == channel.FORGED


def test_a_reflected_datagram_is_refused() -> None:
    """The ground's own datagrams sent back to it (same key, same numbers) are the wrong
    direction, so are the UAV's sent to the UAV."""
    k = keys.new("uav1")
    down = channel.Sender(k, routes.GROUND, 1).seal(wire.target_key("uav1"), b"{}", NOW)
    got = channel.Receiver(k, routes.GROUND).take(down, NOW)
    assert isinstance(got, channel.Refused) and got.reason == channel.WRONG_WAY
    up = channel.Sender(k, routes.UAV, 1).seal(POSE, b"{}", NOW)
    got = channel.Receiver(k, routes.UAV).take(up, NOW)
    assert isinstance(got, channel.Refused) and got.reason == channel.WRONG_WAY


def test_each_side_takes_only_what_the_other_may_send() -> None:
    """The UAV sends its own pose only; the ground sends it its target and its peers' poses
    and states. Sealed with the right key, anything else is refused."""
    k = keys.new("uav1")
    up, ground = channel.Sender(k, routes.UAV, 1), channel.Receiver(k, routes.GROUND)
    for key in (
        wire.pose_key("uav2"),
        wire.status_key("uav1"),
        wire.command_key("uav1"),
        wire.CLOCK_KEY,
        wire.ALL_POSES,
    ):
        got = ground.take(up.seal(key, b"{}", NOW), NOW)
        assert isinstance(got, channel.Refused) and got.reason == channel.NOT_ALLOWED, key
    down, uav = channel.Sender(k, routes.GROUND, 1), channel.Receiver(k, routes.UAV)
    ok = [wire.target_key("uav1"), wire.pose_key("uav2"), wire.state_key("uav3")]
    for key in ok:
        assert isinstance(uav.take(down.seal(key, b"{}", NOW), NOW), channel.Sample), key
    for key in (
        wire.target_key("uav2"),
        wire.pose_key("uav1"),
        wire.state_key("uav1"),
        wire.CLOCK_KEY,
        wire.ASSIGNMENT_KEY,
        wire.ALL_STATES,
    ):
        got = uav.take(down.seal(key, b"{}", NOW), NOW)
        assert isinstance(got, channel.Refused) and got.reason == channel.NOT_ALLOWED, key


def test_routes_send_what_the_other_side_takes() -> None:
    for key in (POSE, wire.pose_key("uav2"), wire.state_key("uav1"), wire.state_key("uav2")):
        assert routes.sends(routes.UAV, "uav1", key) == (key == POSE)
        assert routes.sends(routes.GROUND, "uav1", key) == (key != POSE and "uav2" in key)


def test_reordered_samples_are_taken_once_and_never_older_than_the_last_on_their_key() -> None:
    _, tx, rx = pair()
    d1 = tx.seal(POSE, b"1", NOW)
    d2 = tx.seal(POSE, b"2", NOW)
    assert isinstance(rx.take(d2, NOW), channel.Sample)
    late = rx.take(d1, NOW)  # within the window, but older than the sample delivered
    assert isinstance(late, channel.Refused) and late.reason == channel.REORDERED
    assert isinstance(rx.take(d1, NOW), channel.Refused)  # and never twice


def test_a_fresh_receiver_refuses_a_session_captured_long_ago() -> None:
    _, tx, _ = pair()
    old = tx.seal(POSE, b"{}", NOW)
    k = tx.key
    later = channel.Receiver(k, routes.GROUND)  # restarted: an empty window
    got = later.take(old, NOW + MAX_SKEW_US + 1)
    assert isinstance(got, channel.Refused) and got.reason == channel.REPLAY
    assert "captured" in got.detail


def test_a_short_or_foreign_datagram_is_a_bad_frame() -> None:
    _, tx, rx = pair()
    d = tx.seal(POSE, b"{}", NOW)
    for bad in (b"", b"\x01" * 10, bytes([9]) + d[1:]):
        got = rx.take(bad, NOW)
        assert isinstance(got, channel.Refused) and got.reason == channel.BAD_FRAME
    with pytest.raises(frame.FrameError):
        tx.seal(POSE, b"x" * frame.MAX_DATAGRAM, NOW)


def test_two_sessions_of_one_key_never_share_a_nonce() -> None:
    """A sender restarted with the clock set back numbers as it did before: its other
    session makes other nonces (another ciphertext of the same sample), and the receiver,
    which has seen those numbers, refuses them until they pass its newest."""
    k, first, rx = pair()
    again = channel.Sender(k, routes.UAV, 2)
    a, b = first.seal(POSE, b"{}", NOW), again.seal(POSE, b"{}", NOW)
    assert a[: frame.HEADER.size - 12] == b[: frame.HEADER.size - 12] and a[-24:] != b[-24:]
    assert isinstance(rx.take(a, NOW), channel.Sample)
    got = rx.take(b, NOW)
    assert isinstance(got, channel.Refused) and got.reason == channel.REPLAY


def test_sequence_numbers_rise_and_follow_the_wall_clock() -> None:
    s = frame.Sequencer()
    assert [s.next(NOW), s.next(NOW), s.next(NOW - 5), s.next(NOW + 10)] == [
        NOW,
        NOW + 1,
        NOW + 2,
        NOW + 10,
    ]


def test_the_window_takes_late_datagrams_within_its_span_only() -> None:
    w = ReplayWindow()
    for seq in (NOW, NOW + 10, NOW + SPAN_US):
        assert w.check(seq, NOW) is None
        w.accept(seq)
    assert w.check(NOW + 5, NOW) is None  # late, never seen, in the span
    assert w.check(NOW + 10, NOW) is not None  # seen
    assert w.check(NOW - 1, NOW) is not None  # behind the span


@given(strategies.arrivals)
def test_the_window_never_takes_a_number_twice(offsets: list[int]) -> None:
    """Whatever arrives, in any order and repeated: each number is taken at most once, and
    none more than the span behind the highest taken before it."""
    w = ReplayWindow()
    taken: set[int] = set()
    for off in offsets:
        seq = NOW + off
        if w.check(seq, NOW) is None:
            assert seq not in taken
            assert w.top is None or seq > w.top - SPAN_US - 1
            w.accept(seq)
            taken.add(seq)


def test_init_writes_one_radio_key_per_uav_in_its_two_directories(tmp_path: Path) -> None:
    """The UAV's directory and its ground bridge's hold the same key; another UAV has
    another key and id; ``--keep`` keeps them, ``--force`` draws new ones."""
    root = tmp_path / "p"
    profile.init(root, ["uav1", "uav2"])
    k1 = keys.load(root / "uav1")
    assert k1 == keys.load(root / secure.ground_bridge("uav1")) and k1.uav == "uav1"
    k2 = keys.load(root / "uav2")
    assert k2.key != k1.key and k2.key_id != k1.key_id
    assert (root / "uav1" / keys.FILE).stat().st_mode & 0o077 == 0
    assert not (root / "planner" / keys.FILE).exists()
    profile.init(root, ["uav1", "uav2"], keep=True)
    assert keys.load(root / "uav1") == k1
    profile.init(root, ["uav1", "uav2"], force=True)
    assert keys.load(root / "uav1") != k1


def test_a_bad_radio_key_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / keys.FILE).write_text(json.dumps({"uav": "uav1", "key_id": 1, "key": "AAAA"}))
    with pytest.raises(UserError, match="32 bytes"):
        keys.load(tmp_path)
    (tmp_path / keys.FILE).write_text("{")
    with pytest.raises(UserError, match="not a radio key"):
        keys.load(tmp_path)
    with pytest.raises(UserError, match="no radio key"):
        keys.load(tmp_path / "absent")


def test_a_uav_may_not_take_a_radio_identitys_name(tmp_path: Path) -> None:
    with pytest.raises(secure.SecureError, match="name of a process identity"):
        profile.init(tmp_path / "p", ["uav1", "router-uav1"])


def test_a_uavs_router_takes_from_the_sim_its_own_vehicles_state_only(tmp_path: Path) -> None:
    """The sim stands in for every vehicle, and reaches each UAV's router over that UAV's
    bus: the router refuses the other vehicles' states from it (they come over the radio
    bridge, as on a real helicopter)."""
    root = tmp_path / "p"
    profile.init(root, ["uav1", "uav2", "uav3"])
    text = (root / secure.uav_router("uav1") / profile.CONFIG).read_text()
    acl = json.loads(text.split("\n", 1)[1])["access_control"]
    assert acl["subjects"] == [{"id": "cn-sim", "cert_common_names": ["sim"]}]
    (rule,) = acl["rules"]
    assert rule["permission"] == "deny" and rule["flows"] == ["ingress"]
    assert rule["key_exprs"] == [wire.state_key("uav2"), wire.state_key("uav3")]
