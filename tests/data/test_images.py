import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from image_factory import scene, write_scene

from elsd_core.data.images import (
    MIN_SIZE,
    ImageError,
    ImageItem,
    InputError,
    decode_image,
    iter_images,
    list_images,
    load_image,
    read_header_size,
)


def enc(ext, img):
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


def test_listing_keys(tmp_path):
    write_scene(tmp_path / "a.png", 20, 20)
    write_scene(tmp_path / "x" / "same.png", 20, 20)
    write_scene(tmp_path / "y" / "same.png", 20, 20)
    write_scene(tmp_path / "y" / "ünï code name.JPG", 20, 20)
    (tmp_path / "notes.txt").write_text("hi")
    (tmp_path / ".hidden.png").write_bytes(b"")
    assert [i.key for i in list_images([tmp_path])] == ["a.png"]
    keys = [i.key for i in list_images([tmp_path], recursive=True)]
    assert keys == ["a.png", "x/same.png", "y/same.png", "y/ünï code name.JPG"]
    # A file given directly: its name, whatever its extension.
    assert [i.key for i in list_images([tmp_path / "notes.txt"])] == ["notes.txt"]
    # Glob: keys relative to the part before the first wildcard.
    keys = [i.key for i in list_images([str(tmp_path / "*" / "same.png")])]
    assert keys == ["x/same.png", "y/same.png"]
    keys = [i.key for i in list_images([str(tmp_path / "**" / "*.png")], recursive=True)]
    assert keys == ["a.png", "x/same.png", "y/same.png"]
    # The same file twice is listed once.
    assert len(list_images([tmp_path / "a.png", tmp_path / "a.png"])) == 1


def test_listing_errors(tmp_path):
    write_scene(tmp_path / "x" / "same.png", 20, 20)
    write_scene(tmp_path / "y" / "same.png", 20, 20)
    with pytest.raises(InputError, match=r"same.png"):
        list_images([tmp_path / "x" / "same.png", tmp_path / "y" / "same.png"])
    with pytest.raises(InputError, match="no such"):
        list_images([tmp_path / "missing"])
    with pytest.raises(InputError, match="no image matches"):
        list_images([str(tmp_path / "*.gif")])
    (tmp_path / "empty").mkdir()
    assert list_images([tmp_path / "empty"]) == []


def test_decode_formats():
    rgb = scene(40, 30)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    img, size = decode_image(enc(".png", bgr))
    assert size == (40, 30) and img.dtype == np.uint8 and img.shape == (30, 40, 3)
    np.testing.assert_array_equal(img, rgb)  # RGB order
    gray, _ = decode_image(enc(".png", bgr[..., 0]))
    assert gray.shape == (30, 40, 3) and (gray[..., 0] == gray[..., 2]).all()
    rgba = np.dstack([bgr, np.zeros((30, 40), np.uint8)])  # fully transparent
    img, _ = decode_image(enc(".png", rgba))
    np.testing.assert_array_equal(img, rgb)  # alpha dropped, not composited
    deep = (np.linspace(0, 65535, 40 * 30).reshape(30, 40)).astype(np.uint16)
    img, _ = decode_image(enc(".png", deep))
    assert img.dtype == np.uint8 and img[0, 0, 0] == 0 and img[-1, -1, 0] == 255
    np.testing.assert_allclose(img[..., 0], deep / 257.0, atol=0.51)


def test_decode_errors():
    good = enc(".jpg", scene(40, 30))
    with pytest.raises(ImageError, match="empty"):
        decode_image(b"")
    with pytest.raises(ImageError, match="truncated"):
        decode_image(good[: len(good) // 2])
    with pytest.raises(ImageError, match="truncated"):
        decode_image(good[:-2])  # only the end marker missing
    decode_image(good + b"trailing data")  # allowed after the end marker
    with pytest.raises(ImageError, match="not a readable image"):
        decode_image(b"this is text, not a png\n" * 10)
    with pytest.raises(ImageError, match=f"{MIN_SIZE}x{MIN_SIZE}"):
        decode_image(enc(".png", np.zeros((1, 1, 3), np.uint8)))
    with pytest.raises(ImageError, match=f"{MIN_SIZE}x{MIN_SIZE}"):
        decode_image(enc(".bmp", np.zeros((4, 100, 3), np.uint8)))  # no header parser: after decode
    png = enc(".png", scene(40, 30))
    with pytest.raises(ImageError):
        decode_image(png[: len(png) // 2])


def test_header_size():
    assert read_header_size(enc(".png", np.zeros((30, 40, 3), np.uint8))) == (40, 30)
    assert read_header_size(enc(".jpg", np.zeros((30, 40, 3), np.uint8))) == (40, 30)
    assert read_header_size(b"GIF89a") is None


def test_huge_jpeg_decoded_reduced():
    big = np.zeros((9000, 12000, 3), np.uint8)
    cv2.rectangle(big, (1000, 1000), (11000, 8000), (255, 255, 255), 40)
    data = enc(".jpg", big)
    del big
    img, size = decode_image(data, max_pixels=4096 * 4096)
    assert size == (12000, 9000)
    assert img.shape == (2250, 3000, 3)  # JPEG's scaled decoding by 4
    small, _ = decode_image(data, max_pixels=1000 * 1000)
    assert small.shape[0] * small.shape[1] <= 1000 * 1000


def test_big_png_resized():
    data = enc(".png", np.zeros((300, 400, 3), np.uint8))
    img, size = decode_image(data, max_pixels=100 * 100)
    assert size == (400, 300) and img.shape[0] * img.shape[1] <= 100 * 100
    assert abs(img.shape[1] / img.shape[0] - 4 / 3) < 0.05


def test_iter_images_in_order_with_errors(tmp_path):
    items = []
    for i in range(12):
        p = tmp_path / f"{i:02d}.png"
        if i % 4 == 3:
            p.write_bytes(b"")
        else:
            write_scene(p, 20 + i, 20)
        items.append(ImageItem(p.name, p))
    for workers in (0, 3):
        out = list(iter_images(items, workers=workers, prefetch=2))
        assert [o.item.key for o in out] == [i.key for i in items]
        for i, o in enumerate(out):
            if i % 4 == 3:
                assert o.image is None and "empty" in o.error
            else:
                assert o.error is None and o.size == (20 + i, 20) == o.original_size


def test_iter_images_bounded_prefetch(tmp_path, monkeypatch):
    import elsd_core.data.images as mod

    started = []
    real = mod._load_item
    monkeypatch.setattr(mod, "_load_item", lambda item, mp: (started.append(item.key), real(item, mp))[1])
    p = write_scene(tmp_path / "a.png", 20, 20)
    items = [ImageItem(f"{i}", p) for i in range(100)]
    it = iter_images(items, workers=2, prefetch=4)
    next(it)
    import time

    time.sleep(0.2)
    assert len(started) <= 6  # never runs ahead of the consumer by more than the prefetch
    it.close()


def test_load_image(tmp_path):
    p = write_scene(tmp_path / "ü.png", 33, 22)
    assert load_image(p).shape == (22, 33, 3)
    with pytest.raises(ImageError, match="cannot read"):
        load_image(tmp_path / "missing.png")


def test_corrupt_png_is_refused_without_decoder_noise(capfd):
    import struct
    import zlib

    import cv2 as _cv2

    png = enc(".png", scene(40, 30))
    with pytest.raises(ImageError, match="CRC error in its 'IDAT' chunk"):
        decode_image(png[:50] + bytes(20) + png[70:])
    with pytest.raises(ImageError, match="truncated PNG"):
        decode_image(png[:-12])
    with pytest.raises(ImageError, match="not a readable image"):
        decode_image(b"GIF89a" + b"\x00junk" * 30)
    err = capfd.readouterr().err
    assert "libpng" not in err and "[ERROR" not in err, err
    # An ancillary chunk with a bad CRC is skipped by libpng: the image still decodes.
    body = b"tEXtkey\x00value"
    chunk = struct.pack(">I", len(body) - 4) + body + struct.pack(">I", zlib.crc32(body) ^ 1)
    _img, size = decode_image(png[:33] + chunk + png[33:])
    assert size == (40, 30)
    decode_image(png + b"trailing bytes")  # data after IEND is allowed
    level = _cv2.utils.logging.getLogLevel()
    assert level != _cv2.utils.logging.LOG_LEVEL_SILENT  # restored after decoding


def test_16_bit_scaled_by_its_high_byte():
    """v * 255 / 65535 = v / 257, rounded: 0x1234 -> 18 (0x12), 0xABCD -> 171 (0xAB),
    0x00FF -> 1, 0xFFFF -> 255, in each channel (BGR in the file, RGB out)."""
    bgr = np.zeros((8, 8, 3), np.uint16)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 0x1234, 0xABCD, 0x00FF
    bgr[0, 0] = 0xFFFF
    img, _ = decode_image(enc(".png", bgr))
    assert img.dtype == np.uint8
    assert img[1, 1].tolist() == [1, 171, 18] and img[0, 0].tolist() == [255, 255, 255]


def test_float_images_are_taken_as_0_to_1():
    """A float32 TIFF: 0.5 -> 128, 0.25 -> 64 (63.75 rounded), 1.5 -> 255 and -0.2 -> 0
    (clipped)."""
    row = np.array([0.5, 0.25, 1.5, -0.2, 0.0, 1.0, 0.5, 0.5], np.float32)
    img, _ = decode_image(enc(".tiff", np.tile(row, (8, 1))))
    assert img.dtype == np.uint8 and img.shape == (8, 8, 3)
    assert img[3, :, 1].tolist() == [128, 64, 255, 0, 0, 255, 128, 128]


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp"])
def test_smallest_accepted_side_is_8(ext):
    img, size = decode_image(enc(ext, np.zeros((8, 8, 3), np.uint8)))
    assert img.shape == (8, 8, 3) and size == (8, 8)
    img, size = decode_image(enc(ext, np.zeros((8, 30, 3), np.uint8)))
    assert size == (30, 8)
    with pytest.raises(ImageError, match="8x8"):
        decode_image(enc(ext, np.zeros((7, 30, 3), np.uint8)))


def _png_header_only(w: int, h: int) -> bytes:
    """A PNG whose chunks are sound (IHDR of w x h grey, a tiny IDAT, IEND) but whose data
    is far too short for its size."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b"\0"))
        + chunk(b"IEND", b"")
    )


def test_non_jpeg_above_400_megapixels_is_refused_before_decoding(monkeypatch):
    """20000 x 20000 = 4e8 pixels is decoded (here: handed to the decoder, stubbed);
    20000 x 20001 is refused from its header alone."""
    decoded = []

    def fake_imdecode(buf, flags):
        decoded.append(len(buf))
        return None

    monkeypatch.setattr(cv2, "imdecode", fake_imdecode)
    with pytest.raises(ImageError, match="not a readable image"):
        decode_image(_png_header_only(20000, 20000))
    assert len(decoded) == 1
    with pytest.raises(ImageError, match="20000x20001; more than 400000000 pixels"):
        decode_image(_png_header_only(20000, 20001))
    assert len(decoded) == 1
