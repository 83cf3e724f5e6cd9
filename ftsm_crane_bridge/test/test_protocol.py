"""Codec, framing and streaming decoder of ftsm_crane_bridge.core.protocol."""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import struct
from pathlib import Path
from types import ModuleType

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ftsm_crane_bridge.core.protocol import (
    DELIMITER,
    FRAME_LEN,
    MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN,
    PROTOCOL_VERSION,
    Command,
    Decoded,
    DecoderCounters,
    FrameDecoder,
    Heartbeat,
    Hello,
    Message,
    MsgType,
    Sample,
    SequenceWindow,
    SeqVerdict,
    Status,
    StatusFlags,
    cobs_decode,
    cobs_encode,
    crc32,
    encode,
    next_seq,
)

VECTORS_DIR = Path(__file__).parent / "vectors"

# Derandomized: the corruption properties hold up to CRC-32's residual error rate
# (about 2**-32 per structurally corrupted frame), so a fixed set of examples keeps CI
# reproducible instead of failing once in a few hundred runs on a true CRC collision.
PROPERTY = settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def load_make_vectors() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "make_vectors", VECTORS_DIR / "make_vectors.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_vectors = load_make_vectors()

# --- strategies -----------------------------------------------------------------------

u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
# Voltages on the millivolt grid survive the round trip exactly.
grid_volts = st.integers(-0x8000, 0x7FFF).map(lambda mv: mv / 1000)
messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(Hello, st.integers(0, 0xFF), u32, u32, st.integers(0, 0x7FFF).map(lambda mv: mv / 1000)),
    st.builds(Status, u32, u32, u32, u32, u32, u32, u32, u32),
    st.just(Heartbeat()),
    st.builds(Command, grid_volts, st.booleans()),
    st.builds(Sample, u32, u16, u16, grid_volts, u16.map(StatusFlags)),
)


@st.composite
def sent_frames(draw: st.DrawFn, max_size: int = 12) -> list[Decoded]:
    """Messages with consecutive (wrapping) sequence numbers, so each one is unique."""
    msgs = draw(st.lists(messages, min_size=1, max_size=max_size))
    start = draw(u16)
    return [Decoded((start + k) % 0x10000, m) for k, m in enumerate(msgs)]


def stream_of(frames: list[Decoded]) -> bytes:
    return b"".join(encode(d.msg, d.seq) for d in frames)


def assert_accounting(stream: bytes, got: list[Decoded], c: DecoderCounters) -> None:
    """Every run between delimiters is accounted for, every dropped byte counted."""
    *complete, tail = stream.split(DELIMITER)
    runs = [r for r in complete if r]
    oversized_tail = len(tail) > MAX_FRAME_LEN - 2
    assert c.frames_ok == len(got)
    assert c.frames_ok + c.crc_errors + c.framing_errors + c.oversize == len(runs) + (
        1 if oversized_tail else 0
    )
    ok_bytes = sum(len(encode(d.msg, d.seq)) - 2 for d in got)
    dropped = sum(map(len, runs)) - ok_bytes + (len(tail) if oversized_tail else 0)
    assert c.bytes_discarded == dropped
    assert 0 <= c.version_errors + c.unknown_types <= c.framing_errors


def in_order_subset(got: list[Decoded], sent: list[Decoded]) -> list[int]:
    """Indices into sent of what was decoded; fails unless each one was sent, in order."""
    index = {d.seq: k for k, d in enumerate(sent)}
    ks = []
    for d in got:
        assert d.seq in index, f"decoded a frame that was never sent: {d}"
        k = index[d.seq]
        assert sent[k] == d, f"decoded {d}, sent {sent[k]}"
        ks.append(k)
    assert ks == sorted(set(ks)), "frames decoded twice or out of order"
    return ks


# --- messages and frames --------------------------------------------------------------

ROUND_TRIP = [
    pytest.param(Hello(), 0, id="hello"),
    pytest.param(Hello(PROTOCOL_VERSION, 250, 0xDEADBEEF, 5.5), 1, id="hello-4kHz"),
    pytest.param(Status(1, 2, 3, 4, 5, 6, 7, 0xFFFF_FFFF), 9, id="status"),
    pytest.param(Heartbeat(), 7, id="heartbeat"),
    pytest.param(Command(0.0, False), 0xFFFF, id="command-disabled"),
    pytest.param(Command(-12.345, True), 2, id="command-negative"),
    pytest.param(Command(32.767, True), 3, id="command-max"),
    pytest.param(Command(-32.768, True), 4, id="command-min"),
    pytest.param(Sample(0, 0, 0, 0.0), 0, id="sample-zero"),
    pytest.param(
        Sample(0xFFFF_FFFF, 4095, 0xFFFF, 5.5, StatusFlags.ENABLED | StatusFlags.FAULT),
        0x8000,
        id="sample-full",
    ),
    pytest.param(Sample(1, 2, 3, -0.001, StatusFlags(0x8000)), 5, id="sample-unknown-flag"),
]


@pytest.mark.parametrize(("msg", "seq"), ROUND_TRIP)
def test_round_trip(msg: Message, seq: int) -> None:
    frame = encode(msg, seq)
    assert frame.startswith(DELIMITER) and frame.endswith(DELIMITER) and DELIMITER not in frame[1:-1]
    assert len(frame) == FRAME_LEN[MsgType[type(msg).__name__.upper()]]
    dec = FrameDecoder()
    assert dec.feed(frame) == [Decoded(seq, msg)]
    assert dec.counters == DecoderCounters(frames_ok=1)


def test_frame_sizes_match_the_spec() -> None:
    # docs/protocol.md, "Frame sizes": header 4 + payload + CRC 4, +1 COBS, +2 delimiters.
    assert dict(FRAME_LEN) == {
        MsgType.HELLO: 22,
        MsgType.HEARTBEAT: 11,
        MsgType.COMMAND: 14,
        MsgType.SAMPLE: 23,
        MsgType.STATUS: 43,
        MsgType.CONFIG_CHUNK: 36,
        MsgType.CONFIG_APPLY: 17,
        MsgType.SET_TARGET: 22,
        MsgType.SET_CONTROL: 13,
        MsgType.ACK: 21,
        MsgType.MCU_STATE: 43,
    }
    assert MAX_PAYLOAD_LEN == 32
    assert MAX_FRAME_LEN == 43
    for msg, seq in ((Hello(), 1), (Heartbeat(), 2), (Command(1.0, True), 3), (Sample(1, 2, 3, 4.0), 4),
                     (Status(), 5)):
        frame = encode(msg, seq)
        assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]


def test_sample_layout_matches_the_table() -> None:
    sample = Sample(0x01020304, 0x0506, 0x0708, -2.0, StatusFlags.WATCHDOG_TRIPPED)
    raw = cobs_decode(encode(sample, 0xA1B2)[1:-1])
    header, payload, crc = raw[:4], raw[4:-4], raw[-4:]
    assert header == bytes([PROTOCOL_VERSION, MsgType.SAMPLE, 0xB2, 0xA1])
    assert payload == bytes.fromhex("04030201 0605 0807 30f8 0200")
    assert crc == crc32(header + payload).to_bytes(4, "little")


def test_hello_layout_matches_the_table() -> None:
    raw = cobs_decode(encode(Hello(2, 1000, 0x0A0B0C0D, 7.5), 0)[1:-1])
    assert raw[4:-4] == bytes.fromhex("02 e8030000 0d0c0b0a 4c1d")


def test_command_layout_matches_the_table() -> None:
    raw = cobs_decode(encode(Command(-1.0, True), 1)[1:-1])
    assert raw[4:-4] == struct.pack("<hB", -1000, 1)


def test_crc_is_crc32_iso_hdlc() -> None:
    assert crc32(b"123456789") == 0xCBF43926
    assert crc32(b"") == 0


def test_sequence_wraps() -> None:
    assert next_seq(0) == 1
    assert next_seq(0xFFFF) == 0
    frames = [encode(Heartbeat(), s) for s in (0xFFFE, 0xFFFF, next_seq(0xFFFF))]
    got = FrameDecoder().feed(b"".join(frames))
    assert [d.seq for d in got] == [0xFFFE, 0xFFFF, 0]


@pytest.mark.parametrize("seq", [-1, 0x10000])
def test_seq_out_of_range_is_refused(seq: int) -> None:
    with pytest.raises(ValueError, match=r"seq=.* outside the u16 range"):
        encode(Heartbeat(), seq)


def test_nan_command_is_representable_but_not_encodable() -> None:
    cmd = Command(math.nan, True)
    assert math.isnan(cmd.voltage)
    with pytest.raises(ValueError, match="not finite; sanitise it"):
        encode(cmd, 0)


@pytest.mark.parametrize("volts", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("enable", [True, False])
def test_non_finite_voltage_is_refused(volts: float, enable: bool) -> None:
    with pytest.raises(ValueError, match=r"Command\.voltage=.* V is not finite"):
        encode(Command(volts, enable), 0)
    with pytest.raises(ValueError, match=r"Sample\.applied_voltage=.* not finite"):
        encode(Sample(0, 0, 0, volts), 0)


@pytest.mark.parametrize("volts", [32.768, -32.769, 40.0, -1e9, 1e300])
def test_out_of_range_voltage_is_refused(volts: float) -> None:
    with pytest.raises(ValueError, match=r"outside \[-32\.768, 32\.767\] V.*clamp"):
        encode(Command(volts, True), 0)


@pytest.mark.parametrize(
    ("volts", "mv"),
    [(1.2344, 1234), (1.2346, 1235), (-1.2346, -1235), (32.7674, 32767), (-0.0, 0)],
)
def test_voltage_rounds_to_the_millivolt(volts: float, mv: int) -> None:
    (got,) = FrameDecoder().feed(encode(Command(volts, True), 0))
    assert got.msg == Command(mv / 1000, True)


@pytest.mark.parametrize(
    ("msg", "field"),
    [
        (Sample(1 << 32, 0, 0, 0.0), "Sample.t_us"),
        (Sample(-1, 0, 0, 0.0), "Sample.t_us"),
        (Sample(0, 0x10000, 0, 0.0), "Sample.cart_adc"),
        (Sample(0, 0, -5, 0.0), "Sample.swing_adc"),
        (Sample(0, 0, 0, 0.0, StatusFlags(0x10000)), "Sample.flags"),
        (Hello(256, 1000), "Hello.protocol_version"),
        (Hello(1, 1 << 32), "Hello.sample_period_us"),
    ],
)
def test_integer_out_of_range_names_the_field(msg: Message, field: str) -> None:
    with pytest.raises(ValueError, match=rf"{field}=.* outside the u\d+ range"):
        encode(msg, 0)


def test_non_message_is_a_type_error() -> None:
    with pytest.raises(TypeError, match="expected one of Hello, Heartbeat, Command, Sample, Status"):
        encode("COMMAND 1.0", 0)  # type: ignore[arg-type]


@given(st.floats(-32.768, 32.767))
@PROPERTY
def test_voltage_quantisation_error_is_half_a_millivolt(volts: float) -> None:
    (got,) = FrameDecoder().feed(encode(Command(volts, True), 0))
    assert isinstance(got.msg, Command)
    assert abs(got.msg.voltage - volts) <= 0.0005 + 1e-12


@given(messages, u16)
@PROPERTY
def test_round_trip_property(msg: Message, seq: int) -> None:
    assert FrameDecoder().feed(encode(msg, seq)) == [Decoded(seq, msg)]


# --- COBS -----------------------------------------------------------------------------


def reference_cobs_encode(data: bytes) -> bytes:
    """Byte-at-a-time COBS (Cheshire & Baker), an independent twin of cobs_encode."""
    out = bytearray([0])
    code_at, code = 0, 1
    for i, byte in enumerate(data):
        if byte:
            out.append(byte)
            code += 1
        if not byte or code == 0xFF:
            out[code_at] = code
            code, code_at = 1, len(out)
            if not byte or i + 1 < len(data):
                out.append(0)
    if code_at < len(out):
        out[code_at] = code
    return bytes(out)


# Long runs without zeros exercise the 254-byte block limit.
cobs_inputs = st.one_of(
    st.binary(max_size=1200),
    st.lists(
        st.one_of(
            st.binary(min_size=250, max_size=520).map(lambda b: b.replace(b"\0", b"\x7f")),
            st.binary(max_size=3),
        ),
        max_size=4,
    ).map(b"".join),
)


@given(cobs_inputs)
@PROPERTY
def test_cobs_round_trip(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert encoded == reference_cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize("bad", [b"\x05\x01\x02", b"\x02\x00", b"\x00", b"\x03\x01"])
def test_cobs_decode_rejects_malformed(bad: bytes) -> None:
    with pytest.raises(ValueError, match="not a valid COBS encoding"):
        cobs_decode(bad)


# --- golden vectors -------------------------------------------------------------------


def wire(d: Decoded) -> tuple[int, object]:
    return d.seq, make_vectors.wire_fields(d.msg)


def load_vectors() -> dict[str, object]:
    doc: dict[str, object] = json.loads((VECTORS_DIR / "protocol_vectors.json").read_text())
    return doc


def test_vectors_file_is_up_to_date() -> None:
    committed = (VECTORS_DIR / "protocol_vectors.json").read_text()
    assert committed == make_vectors.render(), (
        "protocol_vectors.json differs from what the codec produces now: if the wire "
        "format changed on purpose, bump PROTOCOL_VERSION, update docs/protocol.md and "
        "run test/vectors/make_vectors.py"
    )


def test_cobs_and_crc_vectors() -> None:
    doc = load_vectors()
    cobs, crcs = doc["cobs"], doc["crc32"]
    assert isinstance(cobs, list) and isinstance(crcs, list)
    for v in cobs:
        raw, encoded = bytes.fromhex(v["raw"]), bytes.fromhex(v["encoded"])
        assert cobs_encode(raw) == encoded
        assert cobs_decode(encoded) == raw
    for v in crcs:
        assert crc32(bytes.fromhex(v["data"])) == v["crc"]


def test_vectors_decode_to_their_messages() -> None:
    doc = load_vectors()
    assert doc["protocol_version"] == PROTOCOL_VERSION
    frames = doc["frames"]
    assert isinstance(frames, list)
    for v in frames:
        msg = make_vectors.from_wire_fields(MsgType[v["type"]], v["fields"])
        assert encode(msg, v["seq"]).hex() == v["frame"], v["name"]
        # compared in wire units: NaN fields (a refused configuration travels) are bit-equal, not ==
        assert [wire(d) for d in FrameDecoder().feed(bytes.fromhex(v["frame"]))] == [wire(Decoded(v["seq"], msg))]


def test_vector_streams_decode_as_committed() -> None:
    streams = load_vectors()["streams"]
    assert isinstance(streams, list)
    for v in streams:
        dec = FrameDecoder()
        data = bytes.fromhex(v["stream"])
        got = dec.feed(data)
        want = [
            Decoded(m["seq"], make_vectors.from_wire_fields(MsgType[m["type"]], m["fields"]))
            for m in v["messages"]
        ]
        assert [wire(d) for d in got] == [wire(d) for d in want], v["name"]
        assert dec.counters == DecoderCounters(**v["counters"]), v["name"]
        assert_accounting(data, got, dec.counters)


# --- streaming decoder ----------------------------------------------------------------


def test_decoder_accepts_bytearray_and_memoryview() -> None:
    frame = encode(Heartbeat(), 1)
    assert FrameDecoder().feed(bytearray(frame)) == [Decoded(1, Heartbeat())]
    assert FrameDecoder().feed(memoryview(frame)) == [Decoded(1, Heartbeat())]


def test_oversize_run_is_dropped_before_its_delimiter() -> None:
    dec = FrameDecoder()
    assert dec.feed(b"\x55" * 41) == []
    assert dec.counters == DecoderCounters()  # still a possible frame: pending
    dec.feed(b"\x55")
    assert dec.counters == DecoderCounters(oversize=1, bytes_discarded=42)
    dec.feed(b"\x55" * 1000)
    frame = encode(Sample(1, 2, 3, 4.0), 9)
    assert dec.feed(frame) == [Decoded(9, Sample(1, 2, 3, 4.0))]
    assert dec.counters == DecoderCounters(frames_ok=1, oversize=1, bytes_discarded=1042)


def test_unknown_type_is_counted_apart() -> None:
    frame = make_vectors.raw_frame(bytes([PROTOCOL_VERSION, 0x3F, 0, 0, 1, 2]))  # a free host -> MCU type
    dec = FrameDecoder()
    assert dec.feed(frame) == []
    assert dec.counters == DecoderCounters(framing_errors=1, unknown_types=1, bytes_discarded=len(frame) - 2)


def test_other_protocol_version_is_counted_apart() -> None:
    body = bytes([PROTOCOL_VERSION + 1, MsgType.HELLO, 0, 0, 2]) + (1000).to_bytes(4, "little")
    frame = make_vectors.raw_frame(body)
    dec = FrameDecoder()
    assert dec.feed(frame) == []
    assert dec.counters == DecoderCounters(
        framing_errors=1, version_errors=1, bytes_discarded=len(frame) - 2
    )


@given(st.binary(max_size=3000))
@PROPERTY
def test_garbage_never_raises_and_is_accounted(data: bytes) -> None:
    dec = FrameDecoder()
    got = dec.feed(data)
    assert_accounting(data, got, dec.counters)


@given(sent_frames())
@PROPERTY
def test_concatenated_frames_all_decode(sent: list[Decoded]) -> None:
    dec = FrameDecoder()
    assert dec.feed(stream_of(sent)) == sent
    assert dec.counters == DecoderCounters(frames_ok=len(sent))


@given(sent_frames(max_size=6))
@PROPERTY
def test_split_at_every_byte_position(sent: list[Decoded]) -> None:
    stream = stream_of(sent)
    for i in range(len(stream) + 1):
        dec = FrameDecoder()
        assert dec.feed(stream[:i]) + dec.feed(stream[i:]) == sent, f"split at {i}"
        assert dec.counters == DecoderCounters(frames_ok=len(sent))
    dec = FrameDecoder()
    assert [d for b in stream for d in dec.feed(bytes([b]))] == sent
    assert dec.counters == DecoderCounters(frames_ok=len(sent))


@st.composite
def mixed_streams(draw: st.DrawFn) -> bytes:
    """Frames, garbage, runs of non-zero bytes and lone delimiters, in any order."""
    parts = draw(
        st.lists(
            st.one_of(
                messages.map(lambda m: encode(m, 0)),
                st.binary(max_size=30),
                st.binary(min_size=15, max_size=60).map(lambda b: b.replace(b"\0", b"\1")),
                st.just(DELIMITER),
            ),
            max_size=12,
        )
    )
    return b"".join(parts)


@given(mixed_streams(), st.lists(st.integers(0, 1000), max_size=8))
@PROPERTY
def test_chunking_never_changes_the_result(stream: bytes, cuts: list[int]) -> None:
    whole = FrameDecoder()
    want = whole.feed(stream)
    chunked = FrameDecoder()
    bounds = [0, *sorted(c % (len(stream) + 1) for c in cuts), len(stream)]
    got = [d for a, b in itertools.pairwise(bounds) for d in chunked.feed(stream[a:b])]
    assert got == want
    assert chunked.counters == whole.counters
    assert_accounting(stream, want, whole.counters)


@given(sent_frames(), st.data())
@PROPERTY
def test_bit_flips_never_yield_a_bad_frame_and_resync(
    sent: list[Decoded], data: st.DataObject
) -> None:
    frames = [encode(d.msg, d.seq) for d in sent]
    stream = bytearray(b"".join(frames))
    bits = data.draw(st.sets(st.integers(0, 8 * len(stream) - 1), min_size=1, max_size=6))
    for bit in bits:
        stream[bit // 8] ^= 1 << (bit % 8)
    hit = {bit // 8 for bit in bits}
    # Each frame carries its own leading delimiter: one whose bytes are intact is decoded,
    # whatever happened to the frame before it.

    dec = FrameDecoder()
    got = dec.feed(bytes(stream))

    decoded = set(in_order_subset(got, sent))
    start = 0
    for k, frame in enumerate(frames):
        end = start + len(frame)  # frame k is stream[start:end], its delimiter at end - 1
        if not hit & set(range(start, end)):
            assert k in decoded, f"intact frame {k} lost after corruption"
        start = end
    assert_accounting(bytes(stream), got, dec.counters)
    assert len(got) < len(sent)


@given(sent_frames(), st.data())
@PROPERTY
def test_truncated_frames_are_dropped_and_counted(
    sent: list[Decoded], data: st.DataObject
) -> None:
    frames = [encode(d.msg, d.seq) for d in sent]
    cut = data.draw(st.sets(st.integers(0, len(frames) - 1), min_size=1))
    kept = []
    stream = b""
    for k, frame in enumerate(frames):
        if k in cut:  # lose the tail of the frame but not its delimiter
            keep = data.draw(st.integers(0, len(frame) - 2))  # frame[0] is the leading 0x00
            stream += frame[:keep] + DELIMITER
            kept.append(keep)
        else:
            stream += frame
    dec = FrameDecoder()
    got = dec.feed(stream)
    assert got == [d for k, d in enumerate(sent) if k not in cut]
    c = dec.counters
    assert c.crc_errors + c.framing_errors == sum(1 for n in kept if n > 1)
    assert c.bytes_discarded == sum(max(n - 1, 0) for n in kept)
    assert_accounting(stream, got, c)


@given(st.binary(max_size=200), sent_frames())
@PROPERTY
def test_resynchronises_after_leading_garbage(garbage: bytes, sent: list[Decoded]) -> None:
    stream = garbage + stream_of(sent)
    dec = FrameDecoder()
    got = dec.feed(stream)
    in_order_subset(got, sent)
    # The leading delimiter ends an unterminated garbage tail: no frame is lost to it.
    assert got == sent
    assert_accounting(stream, got, dec.counters)


# --- sequence windows -----------------------------------------------------------------


def test_window_counts_gaps_across_the_wrap() -> None:
    w = SequenceWindow()
    got = [w.check(s) for s in (65533, 65534, 1, 2, 5)]
    assert got == [(SeqVerdict.NEW, 0), (SeqVerdict.NEW, 0), (SeqVerdict.NEW, 2), (SeqVerdict.NEW, 0),
                   (SeqVerdict.NEW, 2)]
    assert w.lost == 4


def test_window_tells_duplicates_reorders_and_replays_apart() -> None:
    w = SequenceWindow()
    verdicts = [w.check(s)[0] for s in (100, 101, 101, 103, 102, 102, 100, 103 - 64, 103 - 63)]
    assert verdicts == [SeqVerdict.NEW, SeqVerdict.NEW, SeqVerdict.DUPLICATE, SeqVerdict.NEW,
                        SeqVerdict.REORDERED, SeqVerdict.DUPLICATE, SeqVerdict.DUPLICATE, SeqVerdict.REPLAYED,
                        SeqVerdict.REORDERED]
    assert [w.count(v) for v in SeqVerdict] == [3, 3, 2, 1]
    w.reset()
    assert w.check(7) == (SeqVerdict.NEW, 0)


@given(u16, st.lists(st.booleans(), min_size=1, max_size=2000))
@PROPERTY
def test_window_counts_exactly_the_dropped(start: int, keep: list[bool]) -> None:
    seqs = [(start + k) % 0x10000 for k, kept in enumerate(keep) if kept]
    w = SequenceWindow()
    assert all(w.check(s)[0] is SeqVerdict.NEW for s in seqs)
    if not seqs:
        return
    first = keep.index(True)
    last = len(keep) - 1 - keep[::-1].index(True)
    assert w.lost == keep[first : last + 1].count(False)


@given(u16, st.lists(st.integers(0, 300), min_size=1, max_size=300))
@PROPERTY
def test_window_acts_on_each_number_at_most_once_and_in_order(start: int, offsets: list[int]) -> None:
    """Whatever a relay does (repeat, reorder, replay), only ever-newer numbers are NEW."""
    w = SequenceWindow()
    taken = [s for s in ((start + o) % 0x10000 for o in offsets) if w.check(s)[0] is SeqVerdict.NEW]
    steps = [(b - a) % 0x10000 for a, b in zip(taken, taken[1:], strict=False)]
    assert all(0 < step < 0x8000 for step in steps)
