"""Camera frames as the camera sends them, decoded only where the tracker looks.

Between frames the tracker needs its search regions at full resolution and,
when it searches the whole image, the whole frame at low resolution. A frame
object gives either:

* :meth:`full` the whole BGR image (cached);
* :meth:`reduced` the whole image at 1/2, 1/4 or 1/8 of its size;
* :meth:`partial` a full-size BGR image whose pixels are right inside a
  rectangle (x0, y0, x1, y1) that covers the area asked for, and undefined
  outside it.

Kinds: :class:`JpegFrame` (Motion JPEG bytes, what webcams send at 720p and
above), :class:`YuyvFrame` (raw YUYV 4:2:2, what they send uncompressed) and
:class:`BgrFrame` (an image already decoded).

How a JPEG is decoded in part. libjpeg-turbo has partial decoding
(``jpeg_skip_scanlines``, ``jpeg_crop_scanline``), but neither binding on
PyPI exposes it: simplejpeg decodes whole images, with DCT scaling
(``min_height``/``min_width``) and into a given buffer; PyTurboJPEG 2.x needs
libjpeg-turbo 3 (Debian 12 ships 2.1.5) and crops only by a lossless
transform that entropy-decodes the whole image anyway. But most of the cost of
a decode is the entropy (Huffman) decoding, which is sequential over the whole
scan, so the cut must be made before it: when the JPEG has restart markers
(DRI; webcams commonly emit one interval per MCU row), each restart interval
is an independently decodable piece (byte aligned, DC predictors reset), and a
rectangle of whole intervals spliced behind the original headers, with the
frame size patched and the markers renumbered, is a valid JPEG of just that
area. It is decoded with a few pixels of margin on every side that is not an
image edge, because chroma upsampling looks at neighbouring samples; inside
the margin the pixels equal those of a full decode exactly (tests assert it).
A JPEG without restart markers is decoded whole.

The decoder is simplejpeg when it is installed (libjpeg-turbo, the same pixels
as OpenCV's decoder here, a little faster), else ``cv2.imdecode``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

try:  # optional: the same libjpeg-turbo pixels, a little faster, scaled decoding by size
    import simplejpeg
except ImportError:  # pragma: no cover - exercised by the fallback test
    simplejpeg = None

_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
# Pixels next to a cut that may differ from a full decode: chroma upsampling (libjpeg's
# "fancy" triangle filter) blends each chroma sample with its neighbours, one chroma sample
# (two pixels at 2x subsampling) either side; the IDCT itself is per 8x8 block, exact.
EDGE = 4
_U16 = struct.Struct(">H")


class FrameError(ValueError):
    """Bytes that are not a frame this module can decode (the message says what is wrong)."""


# --------------------------------------------------------------------------- JPEG structure


@dataclass(frozen=True)
class JpegLayout:
    """What partial decoding needs from a baseline JPEG's headers.

    Attributes
    ----------
    width, height : int
        Image size, pixels.
    mcu : (int, int)
        MCU width and height, pixels (16 x 16 for 4:2:0, 16 x 8 for 4:2:2, 8 x 8 for 4:4:4).
    mcus : (int, int)
        MCUs per row and MCU rows.
    restart : int
        Restart interval in MCUs, 0 if the scan has no restart markers.
    sof_size_at : int
        Offset of the SOF segment's height field (height then width, big-endian u16).
    scan_at : int
        Offset of the first byte of entropy-coded data.
    """

    width: int
    height: int
    mcu: tuple[int, int]
    mcus: tuple[int, int]
    restart: int
    sof_size_at: int
    scan_at: int

    @property
    def splittable(self) -> bool:
        """Restart intervals tile the image: whole rows, or rows cut into equal intervals."""
        r, per_row = self.restart, self.mcus[0]
        return r > 0 and (per_row % r == 0 or r % per_row == 0)


def jpeg_layout(data: bytes) -> JpegLayout:
    """Parse the headers of a baseline (or extended sequential) JPEG up to its scan.

    Raises :class:`FrameError` for bytes that are not a JPEG or a progressive,
    lossless or multi-scan one (the caller then decodes it whole).
    """
    if len(data) < 4 or data[0] != 0xFF or data[1] != 0xD8:
        raise FrameError("not a JPEG (no SOI marker)")
    i, n = 2, len(data)
    restart, sof = 0, None
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise FrameError(f"JPEG header damaged at byte {i}")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = _U16.unpack_from(data, i + 2)[0]
        seg = i + 4
        if length < 2 or seg + length - 2 > n:
            raise FrameError(f"JPEG segment 0x{marker:02X} at byte {i} runs past the end")
        if marker in (0xC0, 0xC1):
            if length < 8:
                raise FrameError("JPEG SOF segment too short")
            h, w = _U16.unpack_from(data, seg + 1)[0], _U16.unpack_from(data, seg + 3)[0]
            nc = data[seg + 5]
            if nc not in (1, 3) or length < 8 + 3 * nc:
                raise FrameError(f"JPEG with {nc} components is not supported here")
            hs = [data[seg + 6 + 3 * c + 1] >> 4 for c in range(nc)]
            vs = [data[seg + 6 + 3 * c + 1] & 15 for c in range(nc)]
            sof = (w, h, 8 * max(hs) if nc > 1 else 8, 8 * max(vs) if nc > 1 else 8, seg + 1, nc)
        elif 0xC2 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            raise FrameError(
                f"JPEG type SOF{marker - 0xC0} (progressive, lossless or arithmetic) is decoded whole"
            )
        elif marker == 0xDD:
            restart = _U16.unpack_from(data, seg)[0]
        elif marker == 0xDA:
            if sof is None:
                raise FrameError("JPEG scan before its frame header")
            w, h, mw, mh, at, nc = sof
            if data[seg] != nc:
                raise FrameError("JPEG with several scans is decoded whole")
            if w == 0 or h == 0:
                raise FrameError("JPEG with no size (DNL) is decoded whole")
            return JpegLayout(w, h, (mw, mh), (-(-w // mw), -(-h // mh)), restart, at, seg + length - 2)
        i = seg + length - 2
    raise FrameError("JPEG ends before its scan")


def decode_jpeg(data: bytes, reduce: int = 1) -> np.ndarray:
    """Whole BGR image, optionally DCT-scaled by ``reduce`` in {1, 2, 4, 8} (size rounded up).

    Strict: a scan that libjpeg finds corrupt (missing or extraneous data, a bad
    Huffman code) is a :class:`FrameError`, not a picture of grey or shifted rows."""
    if simplejpeg is not None:
        try:
            if reduce == 1:
                return simplejpeg.decode_jpeg(data, "BGR", strict=True)
            h, w = simplejpeg.decode_jpeg_header(data)[:2]
            return simplejpeg.decode_jpeg(
                data, "BGR", min_height=-(-h // reduce), min_width=-(-w // reduce), strict=True
            )
        except ValueError as e:
            raise FrameError(f"cannot decode the JPEG: {e}") from None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), _REDUCED.get(reduce, cv2.IMREAD_COLOR))
    if img is None:
        raise FrameError("cannot decode the JPEG")
    return img


def restart_starts(data: bytes, scan_at: int, count: int, known: list[int] | None = None) -> list[int]:
    """Offsets where restart intervals start, at least the first ``count`` + 1 of them
    when the scan has that many (continuing the list ``known`` if given).

    In entropy-coded data a 0xFF byte is always followed by a stuffed 0x00 or a
    marker, so every 0xFF 0xD0-0xD7 pair is a restart marker.
    """
    starts = known if known is not None else [scan_at]
    if len(starts) > count:
        return starts
    a = np.frombuffer(data, np.uint8, offset=starts[-1])
    at = np.flatnonzero((a[:-1] == 0xFF) & ((a[1:] & 0xF8) == 0xD0))
    starts.extend((at + (starts[-1] + 2)).tolist())
    return starts


def check_restarts(data: bytes, lay: JpegLayout) -> list[int]:
    """Every restart interval's start offset, after checking that the markers tell the truth.

    A camera's (or an attacker's) damaged frame can have restart markers missing,
    extra or out of order; trusting them would splice pieces of the wrong rows
    into the area the tracker reads and move the beads. The markers must be
    exactly as many as the image's size needs (one interval per ``restart``
    MCUs), numbered RST0..RST7 in turn, with data in every interval; else
    :class:`FrameError` (the frame is damaged: skipped and counted, never tracked).

    Returns the list :func:`restart_starts` would build, whole.
    """
    total = lay.mcus[0] * lay.mcus[1]
    want = -(-total // lay.restart)
    end = _scan_end(data)
    a = np.frombuffer(data, np.uint8, count=end, offset=0)[lay.scan_at :]
    ff = np.flatnonzero(a[:-1] == 0xFF)  # few: each is a stuffed 0xFF 0x00 or a marker
    at = ff[(a[ff + 1] & 0xF8) == 0xD0]
    if len(at) != want - 1:
        raise FrameError(
            f"damaged JPEG: {len(at)} restart markers where its {lay.width}x{lay.height} "
            f"pixels need {want - 1}"
        )
    if len(at):
        numbers = a[at + 1] & 7
        bad = np.flatnonzero(numbers != (np.arange(len(at)) & 7))
        if len(bad):
            raise FrameError(f"damaged JPEG: restart marker {int(bad[0])} is out of order")
        gaps = np.diff(np.concatenate(([-2], at, [len(a)])))
        if (gaps <= 2).any():
            raise FrameError("damaged JPEG: an empty restart interval")
    return [lay.scan_at] + (at + (lay.scan_at + 2)).tolist()


def _scan_end(data: bytes) -> int:
    end = data.rfind(b"\xff\xd9")
    return end if end > 0 else len(data)


def interval_box(lay: JpegLayout, cols: tuple[int, int], rows: tuple[int, int]) -> tuple[int, int, int, int]:
    """MCU ranges ``(c0, c1, m0, m1)`` widened to whole restart intervals."""
    per_row, r = lay.mcus[0], lay.restart
    c0, c1 = cols
    m0, m1 = rows
    if r % per_row == 0:  # an interval is k whole rows
        k = r // per_row
        return 0, per_row, (m0 // k) * k, min(lay.mcus[1], -(-m1 // k) * k)
    return (c0 // r) * r, min(per_row, -(-c1 // r) * r), m0, m1


def splice_region(
    data: bytes, lay: JpegLayout, box: tuple[int, int, int, int], starts: list[int] | None = None
) -> tuple[bytes, tuple[int, int, int, int]]:
    """A JPEG of the MCUs in ``box`` = ``(c0, c1, m0, m1)`` (from :func:`interval_box`).

    Returns the JPEG and where it lies in the image, ``(x, y, w, h)`` in pixels.
    ``starts`` is a list of known interval offsets to reuse and extend.
    """
    per_row, r = lay.mcus[0], lay.restart
    c0, c1, m0, m1 = box
    if r % per_row == 0:
        k = r // per_row
        wanted = list(range(m0 // k, -(-m1 // k)))
    else:
        q = per_row // r
        wanted = [row * q + i for row in range(m0, m1) for i in range(c0 // r, c1 // r)]
    w_px = min(lay.width - c0 * lay.mcu[0], (c1 - c0) * lay.mcu[0])
    h_px = min(lay.height - m0 * lay.mcu[1], (m1 - m0) * lay.mcu[1])
    starts = restart_starts(data, lay.scan_at, wanted[-1] + 1, starts)
    end = _scan_end(data) if len(starts) <= wanted[-1] + 1 else None
    pieces = []
    for j, iv in enumerate(wanted):
        if iv >= len(starts):
            raise FrameError("JPEG has fewer restart intervals than its size needs")
        a = starts[iv]
        b = starts[iv + 1] - 2 if iv + 1 < len(starts) else end  # up to the RST that ends it
        pieces.append(data[a:b])
        if j + 1 < len(wanted):
            pieces.append(bytes((0xFF, 0xD0 + (j & 7))))
    head = bytearray(data[: lay.scan_at])
    _U16.pack_into(head, lay.sof_size_at, h_px)
    _U16.pack_into(head, lay.sof_size_at + 2, w_px)
    return bytes(head) + b"".join(pieces) + b"\xff\xd9", (c0 * lay.mcu[0], m0 * lay.mcu[1], w_px, h_px)


def merge_boxes(boxes: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Replace boxes ``(c0, c1, m0, m1)`` by their bounding box where that costs no more MCUs
    than the two apart (overlapping boxes are otherwise decoded twice over the overlap, which
    is cheaper than decoding what lies between them)."""

    def area(b):
        return (b[1] - b[0]) * (b[3] - b[2])

    out = list(boxes)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                u = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))
                if area(u) <= area(a) + area(b):
                    out[i] = u
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out


# --------------------------------------------------------------------------- frames

Rect = tuple[int, int, int, int]


def _clip(rect, w, h) -> Rect:
    x0, y0, x1, y1 = rect
    return max(0, int(x0)), max(0, int(y0)), min(w, int(x1)), min(h, int(y1))


class BgrFrame:
    """An image already decoded: every view is the image itself."""

    kind = "bgr"

    def __init__(self, image: np.ndarray):
        self.image = image
        self.size = (image.shape[1], image.shape[0])

    def full(self) -> np.ndarray:
        return self.image

    def reduced(self, factor: int) -> np.ndarray:
        return cv2.resize(
            self.image, (-(-self.size[0] // factor), -(-self.size[1] // factor)), interpolation=cv2.INTER_AREA
        )

    def partial(self, rects, out: np.ndarray | None = None) -> tuple[np.ndarray, list[Rect]]:
        return self.image, [(0, 0) + self.size]


class JpegFrame:
    """One Motion JPEG frame's bytes; decoded whole, scaled or in part on demand.

    Parameters
    ----------
    data : bytes-like
        The JPEG as the camera sent it.
    """

    kind = "mjpg"

    def __init__(self, data):
        self.data = bytes(data)
        self.size: tuple[int, int] | None  # (w, h); None when only a decode can tell
        try:
            self.layout: JpegLayout | None = jpeg_layout(self.data)
            self.size = (self.layout.width, self.layout.height)
        except FrameError:
            self.layout = None
            if simplejpeg is not None:
                try:
                    h, w = simplejpeg.decode_jpeg_header(self.data)[:2]
                except ValueError as e:
                    raise FrameError(f"not a decodable JPEG: {e}") from None
                self.size = (w, h)
            else:
                self.size = None
        self._full: np.ndarray | None = None
        self._starts: list[int] | None = None
        if self.layout is not None and self.layout.restart > 0:
            self._starts = check_restarts(self.data, self.layout)  # FrameError: damaged

    def full(self) -> np.ndarray:
        if self._full is None:
            self._full = decode_jpeg(self.data)
            self.size = (self._full.shape[1], self._full.shape[0])
        return self._full

    def reduced(self, factor: int) -> np.ndarray:
        if factor not in (1, 2, 4, 8):
            raise ValueError(f"a JPEG scales by 1, 2, 4 or 8, not {factor}")
        if self._full is not None:
            return BgrFrame(self._full).reduced(factor) if factor > 1 else self._full
        return decode_jpeg(self.data, factor)

    def partial(self, rects, out: np.ndarray | None = None) -> tuple[np.ndarray, list[Rect]]:
        """A full-size image that is right inside the returned rectangles, which cover ``rects``.

        ``rects`` is one (x0, y0, x1, y1) or a list of them; ``out`` a (h, w, 3)
        uint8 buffer to decode into (reused between frames), whose pixels outside
        the returned rectangles are undefined.
        """
        rects = _as_rects(rects)
        lay = self.layout
        if self._full is not None or lay is None or not lay.splittable:
            full = self.full()
            return full, [(0, 0, full.shape[1], full.shape[0])]
        w, h = lay.width, lay.height
        whole = [(0, 0, w, h)]
        mw, mh = lay.mcu
        boxes = []
        for rect in rects:
            x0, y0, x1, y1 = _clip(rect, w, h)
            if x1 <= x0 or y1 <= y0:
                continue
            # EDGE pixels of margin where the cut is inside the image: upsampling looks across it
            boxes.append(
                interval_box(
                    lay,
                    (max(0, (x0 - EDGE) // mw), min(lay.mcus[0], -(-(x1 + EDGE) // mw))),
                    (max(0, (y0 - EDGE) // mh), min(lay.mcus[1], -(-(y1 + EDGE) // mh))),
                )
            )
        boxes = merge_boxes(boxes)
        if (
            not boxes
            or sum((c1 - c0) * (m1 - m0) for c0, c1, m0, m1 in boxes) >= 0.7 * lay.mcus[0] * lay.mcus[1]
        ):
            return self.full(), whole
        if out is None or out.shape != (h, w, 3):
            out = np.zeros((h, w, 3), np.uint8)
        if self._starts is None:
            self._starts = check_restarts(self.data, lay)
        valid = []
        for box in sorted(boxes, key=lambda b: b[2]):
            piece, (px, py, pw, ph) = splice_region(self.data, lay, box, self._starts)
            if pw == w and simplejpeg is not None:
                # a band of whole rows (webcams' one interval per row): decoded in place, no
                # copy; boxes never overlap once merged, so its margin rows spoil no neighbour
                try:
                    part = simplejpeg.decode_jpeg(piece, "BGR", strict=True, buffer=out[py : py + ph])
                except ValueError as e:
                    raise FrameError(f"cannot decode the JPEG: {e}") from None
                if part.shape[:2] != (ph, pw):
                    raise FrameError(
                        f"partial JPEG decoded to {part.shape[1]}x{part.shape[0]}, expected {pw}x{ph}"
                    )
                valid.append((0, py + (EDGE if py > 0 else 0), w, py + ph - (EDGE if py + ph < h else 0)))
                continue
            part = decode_jpeg(piece)
            if part.shape[:2] != (ph, pw):
                raise FrameError(
                    f"partial JPEG decoded to {part.shape[1]}x{part.shape[0]}, expected {pw}x{ph}"
                )
            # exact inside: drop the margin on every side that is not an image edge, and
            # write only that (pieces may overlap, and a margin must not spoil a neighbour)
            v = (
                px + (EDGE if px > 0 else 0),
                py + (EDGE if py > 0 else 0),
                px + pw - (EDGE if px + pw < w else 0),
                py + ph - (EDGE if py + ph < h else 0),
            )
            out[v[1] : v[3], v[0] : v[2]] = part[v[1] - py : v[3] - py, v[0] - px : v[2] - px]
            valid.append(v)
        return out, valid


def _as_rects(rects) -> list:
    if len(rects) == 4 and all(isinstance(v, (int, float, np.integer, np.floating)) for v in rects):
        return [tuple(rects)]
    return [tuple(r) for r in rects]


class YuyvFrame:
    """One raw YUYV (4:2:2) frame, shape (h, w, 2); converted to BGR where needed."""

    kind = "yuyv"

    def __init__(self, raw: np.ndarray):
        raw = np.ascontiguousarray(raw)
        if raw.ndim != 3 or raw.shape[2] != 2 or raw.dtype != np.uint8 or raw.shape[1] % 2:
            raise FrameError(
                f"expected an (h, w, 2) uint8 YUYV frame of even width, got {raw.shape} {raw.dtype}"
            )
        self.raw = raw
        self.size = (raw.shape[1], raw.shape[0])
        self._full: np.ndarray | None = None

    def full(self) -> np.ndarray:
        if self._full is None:
            self._full = cv2.cvtColor(self.raw, cv2.COLOR_YUV2BGR_YUYV)
        return self._full

    def reduced(self, factor: int) -> np.ndarray:
        """Every ``factor``-th row and column (converted only there)."""
        if self._full is not None:
            return self._full[::factor, ::factor].copy()
        rows = np.ascontiguousarray(self.raw[::factor])
        return np.ascontiguousarray(cv2.cvtColor(rows, cv2.COLOR_YUV2BGR_YUYV)[:, ::factor])

    def partial(self, rects, out: np.ndarray | None = None) -> tuple[np.ndarray, list[Rect]]:
        w, h = self.size
        if out is None or out.shape != (h, w, 3):
            out = np.zeros((h, w, 3), np.uint8)
        valid = []
        for rect in _as_rects(rects):
            x0, y0, x1, y1 = _clip(rect, w, h)
            x0 -= x0 % 2  # a pixel pair shares its chroma
            x1 += x1 % 2
            if x1 <= x0 or y1 <= y0:
                continue
            out[y0:y1, x0:x1] = cv2.cvtColor(
                np.ascontiguousarray(self.raw[y0:y1, x0:x1]), cv2.COLOR_YUV2BGR_YUYV
            )
            valid.append((x0, y0, x1, y1))
        return out, valid


# A camera frame with its conversion put off: each has ``size`` (w, h) (None for a JPEG
# whose header does not say), ``full()``, ``reduced(factor)`` and ``partial(rects, out)``.
CameraFrame = BgrFrame | JpegFrame | YuyvFrame


def from_capture(buf) -> np.ndarray | JpegFrame | YuyvFrame:
    """Wrap what a capture returned with its conversion off: JPEG bytes (a 1-D or 1-row
    uint8 array), a YUYV (h, w, 2) array; a decoded BGR (h, w, 3) image is returned as is."""
    a = np.asarray(buf)
    if a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
        return a
    if a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 2:
        return YuyvFrame(a)
    if a.dtype == np.uint8 and (a.ndim == 1 or (a.ndim == 2 and a.shape[0] == 1)):
        return JpegFrame(a.tobytes())
    raise FrameError(
        f"the camera delivered a {a.shape} {a.dtype} buffer, which is neither JPEG bytes, YUYV nor BGR"
    )


# --------------------------------------------------------------------------- the tracker's side


def _inside(r: Rect, v: Rect) -> bool:
    return v[0] <= r[0] and v[1] <= r[1] and r[2] <= v[2] and r[3] <= v[3]


class RegionDecoder:
    """Decodes a camera frame only inside the rectangles the tracker is about to read.

    The tracker says where (its ``RegionRequest``: where it searched last frame,
    grown by how far region growing reads and by the head's recent motion); the
    rectangles a caller adds (the eyes where they were last frame, the head pose's
    rigid texture) are decoded with them. If the
    tracker then read outside what was decoded (a sudden movement), it puts its
    own state back and the frame is decoded whole with :meth:`retry`, so the
    result is always the one a full decode gives.
    """

    def __init__(self):
        self._canvas: np.ndarray | None = None
        self.partial = 0  # frames tracked from a partial decode
        self.whole = 0  # frames tracked from a whole decode (no area known, or no DRI)
        self.retried = 0  # partial decodes that did not cover the search: tracked again
        # the last frame's decoded image and the rectangles of it that are right
        self.image: np.ndarray | None = None
        self.valid: list[Rect] = []

    def pixels(self, frame: CameraFrame, rects: list[Rect]) -> np.ndarray:
        """An image of ``frame`` that is right inside ``rects``: the last decode when it
        covers them, else those rectangles decoded too (the rest as it was)."""
        size = frame.size
        if self.image is not None and size is not None:
            wanted = [_clip(r, *size) for r in rects]
            if all(any(_inside(r, v) for v in self.valid) for r in wanted):
                return self.image
        if isinstance(frame, BgrFrame) or size is None or self._canvas is None:
            return frame.full()
        img, valid = frame.partial(rects, self._canvas)  # FrameError: damaged, not tracked
        self.valid = self.valid + valid
        self.image = img
        return img

    def decode(
        self, frame: CameraFrame, areas: Sequence[Rect], extra: Sequence[Rect] = ()
    ) -> tuple[np.ndarray, list[Rect] | None]:
        """``frame`` decoded inside ``areas`` (x0, y0, x1, y1), with the ``extra``
        rectangles too (the eyes, the nose's texture) when there are areas at all.

        Returns the image and the rectangles of it that are right, or None for those when
        the image is whole (no areas, a frame that cannot be cut, or one whose cut would
        cost as much as all of it). :attr:`image` and :attr:`valid` are what was decoded.
        Raises :class:`FrameError` for a damaged frame (before anything is tracked).
        """
        size = frame.size
        self.image, self.valid = None, []
        if size is None or not areas or isinstance(frame, BgrFrame):
            # no size in the header, no area known yet, or already decoded: nothing to cut
            self.whole += 1
            return self._full(frame), None
        rects = list(areas)
        rects += [_clip(r, *size) for r in extra]
        if self._canvas is None or self._canvas.shape[:2] != (size[1], size[0]):
            self._canvas = np.zeros((size[1], size[0], 3), np.uint8)
        img, valid = frame.partial(rects, self._canvas)  # FrameError: damaged, not tracked
        self.image, self.valid = img, valid
        if valid == [(0, 0, size[0], size[1])]:
            self.whole += 1
            return img, None
        self.partial += 1
        return img, valid

    def retry(self, frame: CameraFrame) -> np.ndarray:
        """The whole of ``frame``, after tracking read beyond its partial :meth:`decode`
        (counted as retried, not as partial)."""
        self.partial -= 1
        self.retried += 1
        return self._full(frame)

    def _full(self, frame: CameraFrame) -> np.ndarray:
        img = frame.full()
        self.image, self.valid = img, [(0, 0, img.shape[1], img.shape[0])]
        return img
