"""Image bytes -> network input: header check, decode, the intrinsics against the image (principal point,
focal lengths), letterbox, normalisation (the request's fields are validated before, in `service/inputs.py`).

The pixel limit is checked on the image header *before* OpenCV allocates anything, so a small file that
claims 100000 x 100000 pixels (a decompression bomb) costs a few microseconds, not gigabytes.
"""

from __future__ import annotations

import functools
import struct
import time
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from model import camera
from model.image_tensor import to_network_tensor
from service.errors import RequestError

SUPPORTED_FORMATS = "JPEG, PNG, BMP or WebP"
# The principal point may lie outside the image (crops), but not absurdly far: beyond this many image
# widths/heights from the image it is a unit or ordering mistake (e.g. cx given in metres or swapped).
PRINCIPAL_POINT_TOLERANCE = 1.0
# A focal length is plausible between these multiples of the image size (fx of the width, fy of the height):
# fields of view from about 176 down to 0.06 degrees. Outside lies a unit mistake (metres, millimetres) or
# a number no camera has, whose letterboxed K would overflow float32 on its way into the network.
FOCAL_MIN_FRACTION = 0.02
FOCAL_MAX_FRACTION = 1000.0


@dataclass(frozen=True)
class ImageHeader:
    format: str  # "jpeg" | "png" | "bmp" | "webp"
    width: int
    height: int


def read_image_header(data: bytes) -> ImageHeader:
    """Format and size from the first bytes of the file, without decoding; RequestError(400) if unreadable."""
    if not data:
        raise RequestError(400, "empty upload", field="image")
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return _png_header(data)
    if data[:2] == b"\xff\xd8":
        return _jpeg_header(data)
    if data[:2] == b"BM":
        return _bmp_header(data)
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return _webp_header(data)
    raise RequestError(400, f"not an image ({SUPPORTED_FORMATS} expected)", field="image")


def _truncated(kind: str) -> RequestError:
    return RequestError(400, f"truncated or corrupt {kind} header", field="image")


def _png_header(data: bytes) -> ImageHeader:
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise _truncated("PNG")
    width, height = struct.unpack(">II", data[16:24])
    return ImageHeader("png", width, height)


# SOFn markers carry the frame size; C4 (DHT), C8 (JPG) and CC (DAC) share the range but are not frames.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_header(data: bytes) -> ImageHeader:
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise _truncated("JPEG")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # stand-alone markers
            pos += 2
            continue
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        if marker in _JPEG_SOF:
            if pos + 9 > len(data):
                break
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            return ImageHeader("jpeg", width, height)
        if marker == 0xDA or length < 2:  # scan data before any frame header
            break
        pos += 2 + length
    raise _truncated("JPEG")


def _bmp_header(data: bytes) -> ImageHeader:
    if len(data) < 26:
        raise _truncated("BMP")
    (dib_size,) = struct.unpack("<I", data[14:18])
    if dib_size == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
        width, height = struct.unpack("<HH", data[18:22])
    else:
        width, height = struct.unpack("<ii", data[18:26])
    return ImageHeader("bmp", abs(width), abs(height))


def _webp_header(data: bytes) -> ImageHeader:
    chunk = data[12:16]
    if chunk == b"VP8 " and len(data) >= 30:
        width, height = struct.unpack("<HH", data[26:30])
        return ImageHeader("webp", width & 0x3FFF, height & 0x3FFF)
    if chunk == b"VP8L" and len(data) >= 25:
        bits = int.from_bytes(data[21:25], "little")
        return ImageHeader("webp", (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1)
    if chunk == b"VP8X" and len(data) >= 30:
        width = int.from_bytes(data[24:27], "little") + 1
        height = int.from_bytes(data[27:30], "little") + 1
        return ImageHeader("webp", width, height)
    raise _truncated("WebP")


def check_pixel_limit(header: ImageHeader, max_pixels: int) -> None:
    """Reject empty or enormous images from the header alone (413 for a decompression bomb)."""
    if header.width <= 0 or header.height <= 0:
        raise RequestError(400, f"{header.format} header declares an empty image", field="image")
    pixels = header.width * header.height
    if pixels > max_pixels:
        raise RequestError(
            413,
            f"image of {header.width}x{header.height} = {pixels} pixels exceeds the limit of {max_pixels}",
            field="image",
        )


def decode_image(data: bytes, max_pixels: int, reduction: int = 1) -> np.ndarray:
    """Bytes -> (H, W, 3) uint8 RGB after the header check; RequestError(400) when OpenCV cannot decode.

    `reduction` r > 1 (JPEG only, see `jpeg_reduction`) has libjpeg decode straight to 1/r of the size in
    the DCT domain, several times faster than a full decode followed by a resize.
    """
    header = read_image_header(data)
    check_pixel_limit(header, max_pixels)
    return _decode_checked(data, header, reduction)


def _decode_checked(data: bytes, header: ImageHeader, reduction: int) -> np.ndarray:
    """Decode bytes whose header was read and checked against the pixel limit."""
    import cv2

    if header.format == "jpeg" and not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        # libjpeg pads a truncated JPEG with grey and only warns; a cut-off frame must not be served.
        raise RequestError(400, "truncated JPEG (no end-of-image marker)", field="image")
    if reduction not in _REDUCED_FLAGS or (reduction > 1 and header.format != "jpeg"):
        raise ValueError(f"reduction {reduction} is not one of 1, 2, 4, 8 (2-8 for JPEG only)")
    flags, is_rgb = _decode_flags(cv2, reduction)
    decoded = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    expected_hw = (header.height // reduction, header.width // reduction)
    if decoded is None or decoded.ndim != 3 or decoded.shape[:2] != expected_hw:
        raise RequestError(400, f"corrupt or truncated {header.format} image", field="image")
    return decoded if is_rgb else cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


_REDUCED_FLAGS = {
    1: "IMREAD_COLOR",
    2: "IMREAD_REDUCED_COLOR_2",
    4: "IMREAD_REDUCED_COLOR_4",
    8: "IMREAD_REDUCED_COLOR_8",
}


def _decode_flags(cv2: ModuleType, reduction: int) -> tuple[int, bool]:
    """imdecode flags for 1/reduction of the size, and whether they give RGB directly.

    Where OpenCV has IMREAD_COLOR_RGB the decoder writes RGB itself (the same pixels as BGR and a channel
    swap, without the swap's pass over the image); older versions decode BGR.
    """
    reduced_color = getattr(cv2, _REDUCED_FLAGS[reduction])
    rgb = getattr(cv2, "IMREAD_COLOR_RGB", None)
    if rgb is None:
        return reduced_color, False
    return (reduced_color & ~cv2.IMREAD_COLOR) | rgb, True


def jpeg_reduction(header: ImageHeader, input_hw: tuple[int, int]) -> int:
    """The largest libjpeg scale 1/r (r = 8, 4, 2) that still leaves the network input a downscale.

    Used only when r divides both sides, so the reduced image is exactly the original scaled by 1/r (pixel
    i covers original pixels [r i, r i + r)) and K follows by the same scale; otherwise 1 (full decode).
    Pixels differ from a full decode plus area resize by about half a grey level on average.
    """
    if header.format != "jpeg":
        return 1
    scale = min(input_hw[0] / header.height, input_hw[1] / header.width)
    for reduction in (8, 4, 2):
        fits = header.width % reduction == 0 and header.height % reduction == 0
        if fits and scale * reduction <= 1.0:
            return reduction
    return 1


# ----------------------------------------------------------------------------------------------------------
# Intrinsics against the image


def check_principal_point(K: np.ndarray, width: int, height: int, from_matrix: bool) -> None:
    """A principal point more than one image size outside the image is a mistake, not a crop."""
    tol = PRINCIPAL_POINT_TOLERANCE
    for axis, (size, name) in enumerate(((width, "cx"), (height, "cy"))):
        value = float(K[axis, 2])
        if not -tol * size <= value <= (1.0 + tol) * size:
            raise RequestError(
                422,
                f"principal point {value:g} is far outside the image (size {size} px)",
                field="K" if from_matrix else name,
            )


def check_focal_lengths(K: np.ndarray, width: int, height: int, from_matrix: bool) -> None:
    """fx and fy within FOCAL_MIN_FRACTION..FOCAL_MAX_FRACTION of the image's width and height, and a skew
    no larger than fx: anything else is no camera, and would reach the network as inf or 0."""
    for axis, (size, name) in enumerate(((width, "fx"), (height, "fy"))):
        value = float(K[axis, axis])
        if not FOCAL_MIN_FRACTION * size <= value <= FOCAL_MAX_FRACTION * size:
            raise RequestError(
                422,
                f"focal length {value:g} px is implausible for an image {size} px "
                f"{'wide' if axis == 0 else 'high'} (allowed {FOCAL_MIN_FRACTION:g} to "
                f"{FOCAL_MAX_FRACTION:g} times that)",
                field="K" if from_matrix else name,
            )
    if abs(float(K[0, 1])) > float(K[0, 0]):
        raise RequestError(422, f"skew K[0][1] = {float(K[0, 1]):g} exceeds fx", field="K")


# ----------------------------------------------------------------------------------------------------------
# Network input


@dataclass(frozen=True)
class PreparedFrame:
    tensor: np.ndarray  # (1, 3, H, W) float32, normalised
    intrinsics: np.ndarray  # (1, 3, 3) float32, network-input pixels
    letterboxed: camera.Letterboxed


def prepare_frame(
    image_rgb: np.ndarray,
    K: np.ndarray,
    input_hw: tuple[int, int],
    mean: tuple[float, float, float],
    std: tuple[float, float, float],
    reduction: int = 1,
) -> PreparedFrame:
    """Letterbox image and K with the training function, then normalise.

    K is always the original frame's; `reduction` r says the decoder already shrank the image by 1/r, so
    the letterbox starts from K scaled by 1/r and the mapping back to original pixels includes it.
    """
    pre_scale = camera.scale_translate(1.0 / reduction, 1.0 / reduction)
    K_decoded = camera.transform_intrinsics(camera.as_intrinsics(K), pre_scale)
    boxed = camera.letterbox(image_rgb, K_decoded, input_hw)
    if reduction != 1:
        boxed = camera.Letterboxed(boxed.image, boxed.intrinsics, boxed.transform @ pre_scale)
    tensor = np.empty((1, 3, *boxed.image.shape[:2]), dtype=np.float32)
    normalise_into(boxed.image, mean, std, tensor[0])
    return PreparedFrame(tensor, boxed.intrinsics.astype(np.float32)[None], boxed)


@functools.lru_cache(maxsize=8)
def _normalisation_table(mean: tuple[float, ...], std: tuple[float, ...]) -> np.ndarray:
    """(3, 256) float32: what `to_network_tensor` makes of each grey level in each channel."""
    levels = np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 3, axis=2)
    table = np.ascontiguousarray(to_network_tensor(levels, mean, std)[:, 0, :])
    table.flags.writeable = False
    return table


def normalise_into(
    image_rgb: np.ndarray, mean: tuple[float, ...], std: tuple[float, ...], out: np.ndarray
) -> None:
    """`to_network_tensor(image_rgb, mean, std)` written into `out` (3, H, W) float32, bit for bit.

    The normalisation is a function of each uint8 value and channel, so a 256-entry table built by
    `to_network_tensor` itself and OpenCV's table look-up give its exact values, in a third less time.
    """
    import cv2

    table = _normalisation_table(tuple(float(v) for v in mean), tuple(float(v) for v in std))
    if out.shape != (3, *image_rgb.shape[:2]) or out.dtype != np.float32:
        height, width = image_rgb.shape[:2]
        raise ValueError(f"out must be float32 (3, {height}, {width}), got {out.dtype} {out.shape}")
    for channel, plane in enumerate(cv2.split(image_rgb)):
        written = cv2.LUT(plane, table[channel], dst=out[channel])
        if written.ctypes.data != out[channel].ctypes.data:  # OpenCV chose a buffer of its own
            out[channel] = written


@dataclass(frozen=True)
class DecodedFrame:
    """A request's image from bytes to network input, with the stage timings the response reports."""

    header: ImageHeader  # the file's format and full size
    image_rgb: np.ndarray  # as decoded: 1/reduction of the file's size
    frame: PreparedFrame
    decode_ms: float
    preprocess_ms: float


def decode_and_prepare(
    data: bytes,
    K: np.ndarray,
    K_from_matrix: bool,
    input_hw: tuple[int, int],
    mean: tuple[float, float, float],
    std: tuple[float, float, float],
    max_pixels: int,
    fast_jpeg_decode: bool,
) -> DecodedFrame:
    """The one path of the service and `LocalPredictor`: header checks before any decode (pixel limit,
    principal point, focal lengths), decode (reduced for a large JPEG when `fast_jpeg_decode`), letterbox,
    normalise."""
    started = time.perf_counter()
    header = read_image_header(data)
    check_pixel_limit(header, max_pixels)
    check_principal_point(K, header.width, header.height, K_from_matrix)
    check_focal_lengths(K, header.width, header.height, K_from_matrix)
    reduction = jpeg_reduction(header, input_hw) if fast_jpeg_decode else 1
    image = _decode_checked(data, header, reduction)
    decoded = time.perf_counter()
    frame = prepare_frame(image, K, input_hw, mean, std, reduction)
    prepared = time.perf_counter()
    return DecodedFrame(header, image, frame, (decoded - started) * 1e3, (prepared - decoded) * 1e3)
