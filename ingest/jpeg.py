"""JPEG bytes without decoding: payload size, dimensions and structural checks; one encoder.

The dedup rule of the paper thresholds "the difference of JPEG payload size" between frames.
The payload here is the entropy-coded scan data: for every SOS (start of scan) segment, the
bytes from the end of its header to the marker that ends the scan, counting the stuffed
``0xFF 0x00`` pairs and any ``RSTn`` restart markers inside it (a fixed number per image
size, so they cancel in a size difference). Everything else (APPn/EXIF, COM, quantisation and
Huffman tables, frame header) is skipped by its length field, so metadata that changes from
frame to frame (timestamps, GPS in EXIF, maker notes) never shows up as "motion". Progressive
JPEGs have several scans; their payloads add up. Bytes after EOI are ignored.

``inspect_jpeg`` reads the headers and searches the entropy-coded data for its end marker;
``jpeg_payload_size`` gets the same number for single-scan files from the headers and the
position of EOI alone. Neither decodes a pixel. Bad input raises ``JpegError`` with a short
machine-friendly ``reason`` (one of ``REASONS``), never another exception.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

# Why a byte string is not a usable JPEG (JpegError.reason).
REASON_EMPTY = "empty"  # zero bytes
REASON_NOT_JPEG = "not_jpeg"  # does not start with SOI (FF D8): another format named .jpg
REASON_TRUNCATED = "truncated"  # ends before EOI: inside a segment or inside the scan data
REASON_BAD_MARKER = "bad_marker"  # no 0xFF where a marker must be, or a reserved/misplaced code
REASON_BAD_SEGMENT = "bad_segment"  # a length field or frame/scan header that is inconsistent
REASON_NO_SCAN = "no_scan"  # reaches EOI without a frame header and at least one scan
REASON_UNDECODABLE = "undecodable"  # structurally sound, but OpenCV cannot decode it
REASONS = (
    REASON_EMPTY,
    REASON_NOT_JPEG,
    REASON_TRUNCATED,
    REASON_BAD_MARKER,
    REASON_BAD_SEGMENT,
    REASON_NO_SCAN,
    REASON_UNDECODABLE,
)

# Marker codes (the byte after 0xFF), ITU-T T.81 table B.1.
EOI, SOS, TEM, APP2 = 0xD9, 0xDA, 0x01, 0xE2
MPF_ID = b"MPF\x00"  # APP2 identifier of a multi-picture file (more JPEGs after EOI)
# Frame headers: SOF0-SOF15 minus DHT (C4), JPG (C8) and DAC (CC), which share the range.
SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
PROGRESSIVE_SOF = frozenset({0xC2, 0xC6, 0xCA})
# Codes followed by a 2-byte length: C0-CF (SOFn, DHT, JPG, DAC), DA-DF (SOS, DQT, DNL, DRI,
# DHP, EXP), E0-EF (APPn), F0-FD (JPGn extensions), FE (COM).
LENGTH_MARKERS = frozenset(range(0xC0, 0xD0)) | frozenset(range(SOS, 0xFF))
SOF_FIXED_BYTES = 8  # length(2) + precision(1) + height(2) + width(2) + components(1)
SOS_FIXED_BYTES = 6  # length(2) + components(1) + Ss, Se, Ah/Al (3)
MAX_SCAN_COMPONENTS = 4

# End of an entropy-coded scan: 0xFF followed by anything but a stuffed 0x00 or an RSTn
# (D0-D7). A regex search runs in C over the scan (about 2.5 GB/s here), twice as fast as a
# Python loop over bytes.find(b"\xff") hits, which stops at every stuffed byte (~1 in 200).
_SCAN_END = re.compile(rb"\xff[^\x00\xd0-\xd7]")


class JpegError(ValueError):
    """Bytes that are not a usable JPEG.

    Attributes:
        reason: one of ``REASONS`` (stable, for manifests and counters).
        message: what is wrong, for humans.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message


@dataclass(frozen=True, slots=True)
class JpegInfo:
    """What the headers and scans of one JPEG say, read without decoding.

    Attributes:
        width, height: image size in pixels (from the frame header).
        components: colour components (1 grey, 3 YCbCr).
        progressive: whether the frame is progressive (several scans).
        num_scans: SOS segments before EOI.
        payload_bytes: entropy-coded scan bytes, summed over scans (see the module docstring).
    """

    width: int
    height: int
    components: int
    progressive: bool
    num_scans: int
    payload_bytes: int


def _u16(data: bytes, pos: int) -> int:
    return (data[pos] << 8) | data[pos + 1]


def _check_start(data: bytes) -> None:
    if not data:
        raise JpegError(REASON_EMPTY, "zero bytes")
    if data[:2] != b"\xff\xd8":
        raise JpegError(REASON_NOT_JPEG, f"no SOI marker: starts with {data[:4].hex()}")


def _next_marker(data: bytes, pos: int) -> tuple[int, int]:
    """(marker code, position after it) of the marker at ``pos``, skipping 0xFF fill bytes."""
    end = len(data)
    if pos >= end:
        raise JpegError(REASON_TRUNCATED, f"ends at byte {end} before EOI")
    if data[pos] != 0xFF:
        raise JpegError(REASON_BAD_MARKER, f"byte {pos} is {data[pos]:#04x}, expected a marker")
    pos += 1
    while pos < end and data[pos] == 0xFF:  # T.81 B.1.1.2: any number of fill bytes
        pos += 1
    if pos >= end:
        raise JpegError(REASON_TRUNCATED, f"ends at byte {end} inside a marker")
    return data[pos], pos + 1


def _segment_error(data: bytes, code: int, pos: int) -> JpegError:
    """The error for a segment of marker ``code`` whose length field at ``pos`` is unusable."""
    if pos + 2 > len(data):
        return JpegError(REASON_TRUNCATED, f"ends inside the length of marker {code:#04x}")
    length = _u16(data, pos)
    if length < 2:
        return JpegError(REASON_BAD_SEGMENT, f"marker {code:#04x} at {pos - 2}: length {length}")
    return JpegError(REASON_TRUNCATED, f"segment {code:#04x} of {length} bytes runs past the end")


def _frame_header(data: bytes, pos: int, end: int) -> tuple[int, int, int]:
    """(width, height, components) of the SOF segment whose length field is at ``pos``."""
    if end - pos < SOF_FIXED_BYTES:
        raise JpegError(REASON_BAD_SEGMENT, f"frame header of {end - pos} bytes")
    height, width, components = _u16(data, pos + 3), _u16(data, pos + 5), data[pos + 7]
    if components == 0 or end - pos != SOF_FIXED_BYTES + 3 * components:
        raise JpegError(
            REASON_BAD_SEGMENT, f"frame header of {end - pos} bytes for {components} components"
        )
    if width == 0 or height == 0:
        # Height 0 defers it to a DNL marker, which libjpeg (OpenCV's decoder) rejects too.
        raise JpegError(REASON_BAD_SEGMENT, f"frame size {width}x{height}")
    return width, height, components


def _check_scan_header(data: bytes, pos: int, end: int) -> None:
    """Validate the SOS header whose length field is at ``pos``."""
    count = data[pos + 2] if end - pos > 2 else 0
    if not 1 <= count <= MAX_SCAN_COMPONENTS or end - pos != SOS_FIXED_BYTES + 2 * count:
        raise JpegError(
            REASON_BAD_SEGMENT, f"scan header of {end - pos} bytes for {count} components"
        )


def _scan_end(data: bytes, start: int) -> int:
    """Position of the marker that ends the entropy-coded data starting at ``start``."""
    found = _SCAN_END.search(data, start)
    if found is None:
        raise JpegError(REASON_TRUNCATED, "ends inside the entropy-coded scan data")
    return found.start()


def _parse(data: bytes, *, scans: bool) -> tuple[int, int, int, bool, int, int, int, int, bool]:
    """``JpegInfo`` fields, walking the markers from SOI; stop at the first SOS unless ``scans``.

    Returns ``JpegInfo``'s six fields, then where the first scan's entropy-coded data starts,
    how many components that scan interleaves, and whether an APP2 ``MPF`` segment announces
    more images after EOI (CIPA DC-007 multi-picture files). A plain tuple: building the frozen
    dataclass costs a third of the header walk of a small file.
    """
    _check_start(data)
    size = len(data)
    pos = 2
    frame: tuple[int, int, int] | None = None
    progressive = False
    num_scans = payload = first_scan = first_scan_components = 0
    multi_picture = False
    while True:
        # Inlined common case (a marker with no fill bytes, well inside the data): the header
        # walk is a quarter of the parse time of a small frame.
        if pos + 4 <= size and data[pos] == 0xFF and data[pos + 1] != 0xFF:
            code = data[pos + 1]
            pos += 2
        else:
            code, pos = _next_marker(data, pos)
        if code == EOI:
            break
        if code == TEM:  # standalone, no length
            continue
        if code not in LENGTH_MARKERS:
            # SOI again, RSTn outside a scan, 0x00 and the reserved codes 02-BF.
            raise JpegError(REASON_BAD_MARKER, f"unexpected marker {code:#04x} at {pos - 2}")
        end = pos + ((data[pos] << 8) | data[pos + 1]) if pos + 2 <= size else pos
        if end < pos + 2 or end > size:
            raise _segment_error(data, code, pos)
        if code == SOS:
            if frame is None:
                raise JpegError(REASON_BAD_SEGMENT, "a scan before the frame header")
            _check_scan_header(data, pos, end)
            num_scans += 1
            if num_scans == 1:
                first_scan, first_scan_components = end, data[pos + 2]
            if not scans:
                break
            scan_end = _scan_end(data, end)
            payload += scan_end - end
            end = scan_end
        elif code == APP2 and data[pos + 2 : pos + 6] == MPF_ID:
            multi_picture = True
        elif code in SOF_MARKERS:
            if frame is not None:
                raise JpegError(REASON_BAD_SEGMENT, "a second frame header")
            frame = _frame_header(data, pos, end)
            progressive = code in PROGRESSIVE_SOF
        pos = end
    if frame is None or num_scans == 0:
        raise JpegError(REASON_NO_SCAN, "EOI without a frame header and a scan")
    first = (first_scan, first_scan_components, multi_picture)
    return (*frame, progressive, num_scans, payload, *first)


def inspect_jpeg(data: bytes, *, search_scans: bool = True) -> JpegInfo:
    """Parse a JPEG without decoding pixels: size, scans and payload bytes.

    With ``search_scans`` every marker is walked and the entropy-coded data searched to its
    end, so a stray marker inside a scan is found too. Without it, a single-scan file is
    checked as ``jpeg_payload_size`` measures it: headers to the first scan and an EOI at the
    very end, which still catches every file cut short (entropy-coded data cannot end in
    ``FF D9``); other files take the full walk. Ingest uses the fast form: the search over
    the scan data was a fifth of pass-through ingest time and finds only damage that a
    decoder would meet anyway.

    Raises:
        JpegError: empty, not a JPEG, truncated, or structurally broken (see ``REASONS``).
    """
    if search_scans:
        return JpegInfo(*_parse(data, scans=True)[:6])
    header = _parse(data, scans=False)
    payload = _single_scan_payload(data, header)
    if payload is None:
        return JpegInfo(*_parse(data, scans=True)[:6])
    width, height, components, progressive, num_scans, _ = header[:6]
    return JpegInfo(width, height, components, progressive, num_scans, payload)


def _single_scan_payload(data: bytes, header: tuple) -> int | None:
    """The payload of a single-scan file from its header walk and EOI position (see
    ``jpeg_payload_size``), or None when the file needs the full walk."""
    _, _, components, progressive, _, _, start, scan_components, more = header
    single_scan = not progressive and scan_components == components and not more
    # EOI right at the end, not after 0xFF fill bytes (which are not payload).
    ends_in_eoi = len(data) - 3 >= start and data[-2:] == b"\xff\xd9" and data[-3] != 0xFF
    return len(data) - 2 - start if single_scan and ends_in_eoi else None


def jpeg_payload_size(data: bytes) -> int:
    """Entropy-coded scan bytes of a JPEG (metadata segments excluded), without decoding.

    Equal to ``inspect_jpeg(data).payload_bytes`` for every well-formed file (see below for
    the one exception), in a fraction of its time: the headers are walked to the first
    scan, and when that scan is the frame's only one it is not searched. A sequential
    (non-progressive) frame codes each component in exactly one scan (T.81 B.2.3), so a first
    scan that interleaves all of them is the only scan, and in a file that ends in EOI its
    data runs to the EOI (entropy-coded data cannot contain ``FF D9``: every 0xFF in it is
    stuffed or a restart marker). Camera and libjpeg baseline files are all of this kind.
    Progressive or non-interleaved files, fill bytes before EOI, multi-picture files (APP2
    ``MPF``) and files that do not end in EOI take the full walk. Two things only the full
    walk (``inspect_jpeg`` with ``search_scans``) sees: vendor bytes after EOI that end in
    ``FF D9`` themselves and are announced nowhere (counted here), and a stray marker
    *inside* the scan data of a single-scan file (flipped bits only a decoder sees).

    Raises:
        JpegError: empty, not a JPEG, truncated (no EOI at the end), or broken headers.
    """
    payload = _single_scan_payload(data, _parse(data, scans=False))
    return _parse(data, scans=True)[5] if payload is None else payload


def jpeg_dimensions(data: bytes) -> tuple[int, int]:
    """``(width, height)`` from the frame header; reads headers only, up to the first scan.

    It does not check the scan data (``jpeg_payload_size`` does): a truncated scan passes.

    Raises:
        JpegError: empty, not a JPEG, or broken/truncated before the first scan.
    """
    width, height, *_ = _parse(data, scans=False)
    return width, height


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """Encode an (H, W, 3) uint8 RGB image as a baseline JPEG with OpenCV (libjpeg).

    Deterministic for one OpenCV build: baseline (not progressive), default Huffman tables
    (no per-image optimisation), 4:2:0 chroma subsampling, no metadata.

    Raises:
        ValueError: wrong shape or dtype, quality outside 1..100, or an encoder failure.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be in 1..100, got {quality}")
    params = [
        cv2.IMWRITE_JPEG_QUALITY,
        int(quality),
        cv2.IMWRITE_JPEG_PROGRESSIVE,
        0,
        cv2.IMWRITE_JPEG_OPTIMIZE,
        0,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
    ]
    ok, encoded = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {rgb.shape} image as JPEG")
    return encoded.tobytes()
