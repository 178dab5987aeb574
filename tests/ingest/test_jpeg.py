"""JPEG payload size without decoding, dimensions, bad input, and the encoder.

Oracles: hand arithmetic on hand-built segments, OpenCV's decoder (for validity and sizes),
and a slow byte-by-byte reference scanner written here from ITU-T T.81 section B.1.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ingest.jpeg import (
    REASONS,
    JpegError,
    encode_jpeg,
    inspect_jpeg,
    jpeg_dimensions,
    jpeg_payload_size,
)

EXIF_FILLER_BYTES = 30_000
WIDTH, HEIGHT = 96, 64


def _image(seed: int = 0, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """(H, W, 3) uint8 noisy texture: its scan data holds many stuffed 0xFF 0x00 pairs."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


def _cv2_jpeg(params: list[int], image: np.ndarray | None = None) -> bytes:
    bgr = _image() if image is None else image
    ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90, *params])
    assert ok
    return data.tobytes()


def _reference_payload(data: bytes) -> int:
    """Slow oracle: walk segments by length, then step byte by byte through each scan."""
    pos, total = 2, 0
    while True:
        assert data[pos] == 0xFF
        code = data[pos + 1]
        if code == 0xD9:
            return total
        length = data[pos + 2] * 256 + data[pos + 3]
        pos += 2 + length
        if code == 0xDA:
            start = pos
            while not (
                data[pos] == 0xFF and data[pos + 1] != 0 and not 0xD0 <= data[pos + 1] <= 0xD7
            ):
                pos += 1
            total += pos - start


def _with_app1(data: bytes, content: bytes) -> bytes:
    """Insert an APP1 segment (FF E1, 2-byte length = 2 + len(content)) right after SOI."""
    segment = b"\xff\xe1" + (2 + len(content)).to_bytes(2, "big") + content
    return data[:2] + segment + data[2:]


def _exif_content() -> bytes:
    # "Exif\0\0" then filler that is full of marker look-alikes (EOI, SOS, 0xFF 0x00), which
    # the parser must skip by the segment's length field, not scan.
    pattern = b"\xff\xd9\xff\xda\xff\x00\x12\x34"
    filler = (pattern * (EXIF_FILLER_BYTES // len(pattern) + 1))[:EXIF_FILLER_BYTES]
    return b"Exif\x00\x00" + filler


def test_exif_block_changes_file_size_but_not_payload() -> None:
    plain = encode_jpeg(_image(), 90)
    with_exif = _with_app1(plain, _exif_content())
    # Hand arithmetic: marker (2) + length field (2) + "Exif\0\0" (6) + filler.
    assert len(with_exif) - len(plain) == 2 + 2 + 6 + EXIF_FILLER_BYTES
    assert jpeg_payload_size(with_exif) == jpeg_payload_size(plain)
    assert jpeg_dimensions(with_exif) == jpeg_dimensions(plain) == (WIDTH, HEIGHT)
    # The hand-made file is a valid JPEG with the same pixels (OpenCV oracle).
    decoded = [
        cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR) for d in (plain, with_exif)
    ]
    np.testing.assert_array_equal(decoded[0], decoded[1])


def test_payload_is_the_bytes_between_scan_header_and_eoi() -> None:
    data = encode_jpeg(_image(), 90)
    sos = data.index(b"\xff\xda")
    scan_start = sos + 2 + (data[sos + 2] << 8 | data[sos + 3])
    # A baseline single-scan file ends with its scan followed by EOI (the last two bytes).
    assert data[-2:] == b"\xff\xd9"
    assert jpeg_payload_size(data) == len(data) - 2 - scan_start
    assert b"\xff\x00" in data[scan_start:]  # the stuffed bytes were there to step over


@pytest.mark.parametrize(
    ("name", "params"),
    [
        ("baseline", []),
        ("progressive", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
        ("restart_markers", [cv2.IMWRITE_JPEG_RST_INTERVAL, 2]),
        ("optimised_huffman", [cv2.IMWRITE_JPEG_OPTIMIZE, 1]),
    ],
)
def test_payload_matches_the_byte_by_byte_reference(name: str, params: list[int]) -> None:
    data = _cv2_jpeg(params)
    info = inspect_jpeg(data)
    assert info.payload_bytes == _reference_payload(data) > 0
    assert (info.width, info.height, info.components) == (WIDTH, HEIGHT, 3)
    assert info.progressive == (name == "progressive")
    assert (info.num_scans > 1) == (name == "progressive")
    if name == "restart_markers":
        assert any(bytes([0xFF, c]) in data for c in range(0xD0, 0xD8))


def test_greyscale_jpeg_has_one_component() -> None:
    grey = _image()[..., 0]
    ok, data = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    info = inspect_jpeg(data.tobytes())
    assert info.components == 1
    assert info.payload_bytes == _reference_payload(data.tobytes())


def test_fill_bytes_before_a_marker_and_data_after_eoi_are_not_payload() -> None:
    data = encode_jpeg(_image(), 90)
    padded = data[:-2] + b"\xff\xff\xff" + data[-2:]  # T.81 B.1.1.2: 0xFF fill before EOI
    trailer = data + b"\xff\xd8 trailing vendor data \xff\xd9"
    assert jpeg_payload_size(padded) == jpeg_payload_size(data)
    assert inspect_jpeg(trailer).payload_bytes == jpeg_payload_size(data)
    assert jpeg_payload_size(data + b"vendor bytes") == jpeg_payload_size(data)


@pytest.mark.parametrize(
    "params",
    [
        [cv2.IMWRITE_JPEG_QUALITY, 92],
        [cv2.IMWRITE_JPEG_PROGRESSIVE, 1],
        [cv2.IMWRITE_JPEG_RST_INTERVAL, 2],
        [cv2.IMWRITE_JPEG_OPTIMIZE, 1],
        [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444],
    ],
)
def test_the_fast_payload_equals_the_full_walk(params: list[int]) -> None:
    data = _cv2_jpeg(params)
    exif = _with_app1(data, _exif_content())
    ok, grey = cv2.imencode(".jpg", _image()[..., 0], params)
    assert ok
    for variant in (data, exif, grey.tobytes()):
        assert jpeg_payload_size(variant) == inspect_jpeg(variant).payload_bytes
        assert jpeg_payload_size(variant) == _reference_payload(variant) > 0
        assert inspect_jpeg(variant, search_scans=False) == inspect_jpeg(variant)
        sos = variant.index(b"\xff\xda")
        for cut in (variant[:-1], variant[:-2], variant[: sos + 100]):  # cut short anywhere
            with pytest.raises(JpegError, match="truncated"):
                inspect_jpeg(cut, search_scans=False)


def test_a_multi_picture_file_is_measured_up_to_its_first_eoi() -> None:
    # CIPA DC-007: APP2 "MPF" announces further JPEGs appended after the first EOI; they
    # end in FF D9 too, so the shortcut must not take the file's last EOI for the scan end.
    data = encode_jpeg(_image(), 90)
    mpf = b"\xff\xe2" + (8).to_bytes(2, "big") + b"MPF\x00II"
    announced = data[:2] + mpf + data[2:] + encode_jpeg(_image(width=16, height=16), 80)
    assert jpeg_payload_size(announced) == jpeg_payload_size(data)


def test_dimensions_are_width_then_height_and_need_no_scan() -> None:
    data = encode_jpeg(_image(width=40, height=24), 90)
    assert jpeg_dimensions(data) == (40, 24)
    sos = data.index(b"\xff\xda")
    assert jpeg_dimensions(data[: sos + 20]) == (40, 24)  # headers only


def _reason(data: bytes) -> str:
    with pytest.raises(JpegError) as caught:
        jpeg_payload_size(data)
    assert caught.value.reason in REASONS
    assert isinstance(caught.value, ValueError) and caught.value.message
    return caught.value.reason


def test_bad_input_gives_a_named_reason() -> None:
    good = encode_jpeg(_image(), 90)
    sos = good.index(b"\xff\xda")
    ok, png = cv2.imencode(".png", _image())
    assert ok
    assert _reason(b"") == "empty"
    assert _reason(png.tobytes()) == "not_jpeg"  # a PNG named .jpg
    assert _reason(b"GIF89a not a jpeg at all") == "not_jpeg"
    assert _reason(good[:-2]) == "truncated"  # no EOI
    assert _reason(good[: sos + 200]) == "truncated"  # ends inside the scan data
    assert _reason(good[:30]) == "truncated"  # ends inside a header segment
    assert _reason(good[:2]) == "truncated"  # SOI only
    assert _reason(good[:-1]) == "truncated"  # ends on the 0xFF of EOI
    assert _reason(b"\xff\xd8\xff\xd9") == "no_scan"


def test_garbage_markers_give_a_named_reason() -> None:
    good = encode_jpeg(_image(), 90)
    after_soi = good[2:]
    assert _reason(b"\xff\xd8\x00\x00" + after_soi) == "bad_marker"  # no 0xFF where due
    assert _reason(b"\xff\xd8\xff\x02\x00\x04ab" + after_soi) == "bad_marker"  # reserved code
    assert _reason(b"\xff\xd8\xff\xd8" + after_soi) == "bad_marker"  # second SOI
    assert _reason(b"\xff\xd8\xff\xd3" + after_soi) == "bad_marker"  # RST outside a scan
    assert _reason(b"\xff\xd8\xff\xfe\x00\x01" + after_soi) == "bad_segment"  # length 1
    sos = good.index(b"\xff\xda")
    middle = sos + 100  # inside the scan data: a reserved code ends the scan, then fails
    with pytest.raises(JpegError, match="bad_marker"):  # the full walk searches the scan
        inspect_jpeg(good[:middle] + b"\xff\x05" + good[middle:])
    sof = good.index(b"\xff\xc0")
    assert sof < sos
    no_frame = good[:sof] + good[sos:]  # the scan comes before any frame header
    assert _reason(no_frame) == "bad_segment"
    twice = good[:sos] + good[sof:sos] + good[sos:]  # two frame headers
    assert _reason(twice) == "bad_segment"


def test_corrupted_bytes_never_raise_anything_but_jpeg_error() -> None:
    good = encode_jpeg(_image(), 90)
    rng = np.random.default_rng(0)
    reasons = set()
    for _ in range(300):
        data = bytearray(good[: int(rng.integers(0, len(good) + 1))])
        for position in rng.integers(0, max(len(data), 1), int(rng.integers(0, 4))):
            if position < len(data):
                data[position] = int(rng.integers(0, 256))
        try:
            jpeg_payload_size(bytes(data))
        except JpegError as error:  # anything else fails the test
            reasons.add(error.reason)
    assert reasons <= set(REASONS)
    assert "truncated" in reasons


def test_encode_jpeg_is_deterministic_baseline_and_decodes() -> None:
    rgb = _image()
    data = encode_jpeg(rgb, 95)
    assert data == encode_jpeg(rgb.copy(), 95)
    info = inspect_jpeg(data)
    assert not info.progressive and (info.width, info.height) == (WIDTH, HEIGHT)
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (HEIGHT, WIDTH, 3)
    # RGB in, RGB order kept: a pure red image decodes red in OpenCV's BGR (channel 2).
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 255
    decoded = cv2.imdecode(np.frombuffer(encode_jpeg(red, 95), np.uint8), cv2.IMREAD_COLOR)
    assert decoded[..., 2].mean() > 240 and decoded[..., 0].mean() < 15


@pytest.mark.parametrize(
    ("image", "quality"),
    [
        (np.zeros((8, 8), np.uint8), 90),
        (np.zeros((8, 8, 4), np.uint8), 90),
        (np.zeros((8, 8, 3), np.float32), 90),
        (np.zeros((8, 8, 3), np.uint8), 0),
        (np.zeros((8, 8, 3), np.uint8), 101),
    ],
)
def test_encode_jpeg_rejects_bad_arguments(image: np.ndarray, quality: int) -> None:
    with pytest.raises(ValueError, match=r"uint8|quality"):
        encode_jpeg(image, quality)
