"""dlib imglab XML landmark files.

``<dataset><images><image file= width= height=><box top= left= width= height=>
<part name='00' x= y=/>...``.  dlib stores integer pixels (its reader accepts nothing
else), so points are rounded on write.  A box is ``(left, top, right, bottom)`` with dlib's
inclusive right/bottom (``right = left + width - 1``).
"""

from __future__ import annotations

import re
from pathlib import Path
from xml.parsers import expat

import numpy as np

from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.validation import (
    N_POINTS,
    LandmarkEntry,
    _check_entries,
    _fail,
    _number,
    _read_bytes,
    validate_points,
)

__all__ = ["read_dlib_xml", "write_dlib_xml"]

_XML_WHAT = "dlib imglab XML (<dataset><images><image file=...><box ...><part name='00' x= y=/>)"


def _xml_int(path, atts, key, tag, line):
    value = atts.get(key)
    if value is None:
        raise _fail(path, f"<{tag}> has no {key}=; expected {_XML_WHAT}", line)
    value = value.strip()
    if not re.fullmatch(r"[+-]?\d+", value, re.ASCII):
        raise _fail(path, f"<{tag} {key}={value[:20]!r}> is not a whole number", line)
    return int(value)


def read_dlib_xml(path) -> list:
    """Read a dlib imglab XML file.

    Returns
    -------
    list of LandmarkEntry
        One per ``<box>`` that has parts, in file order, with ``image`` (the
        ``file`` attribute), ``box`` ``(left, top, right, bottom)`` inclusive,
        and ``image_size`` when the image has width and height.  Boxes
        without parts (plain detection boxes) carry no landmarks and are
        skipped.

    Raises
    ------
    LandmarkFileError
        Names the file and the line of the bad element.
    """
    data = _read_bytes(path)
    if not data.strip():
        raise _fail(path, f"empty file; expected {_XML_WHAT}")
    entries = []
    stack: list[str] = []
    state: dict = {}  # the open <image>, <box> and its parts
    parser = expat.ParserCreate()

    def line():
        return parser.CurrentLineNumber

    def no_doctype(*_):
        # dlib never writes one; refusing DTDs rules out entity-expansion bombs.
        raise _fail(path, "a DOCTYPE is not allowed; expected " + _XML_WHAT, line())

    def start(tag, atts):
        parent = stack[-1] if stack else None
        if parent is None and tag != "dataset":
            raise _fail(path, f"root element <{tag[:40]}>; expected <dataset>", line())
        if tag == "image" and parent == "images":
            if "file" not in atts:
                raise _fail(path, "<image> has no file=; expected " + _XML_WHAT, line())
            size = None
            if "width" in atts and "height" in atts:
                size = (_xml_int(path, atts, "width", tag, line()), _xml_int(path, atts, "height", tag, line()))
                if size[0] <= 0 or size[1] <= 0:
                    size = None  # dlib writes 0 x 0 for unknown sizes
            state["image"] = (atts["file"], size)
        elif tag == "box" and parent == "image":
            left, top = _xml_int(path, atts, "left", tag, line()), _xml_int(path, atts, "top", tag, line())
            width, height = _xml_int(path, atts, "width", tag, line()), _xml_int(path, atts, "height", tag, line())
            state["box"] = (left, top, left + width - 1, top + height - 1)
            state["box_line"] = line()
            state["parts"] = {}
        elif tag == "part" and parent == "box":
            name = atts.get("name", "")
            if not re.fullmatch(r"\d+", name, re.ASCII) or int(name) >= N_POINTS:
                raise _fail(path, f"<part name={name[:20]!r}>; expected names 00 to {N_POINTS - 1}", line())
            if int(name) in state["parts"]:
                raise _fail(path, f"part {name} appears twice in one box; expected each once", line())
            xy = []
            for key in ("x", "y"):
                if key not in atts:
                    raise _fail(path, f"<part name='{name}'> has no {key}=", line())
                xy.append(_number(atts[key].strip(), path, line(), f"a number in {key}="))
            state["parts"][int(name)] = (xy, line())
        stack.append(tag)

    def end(tag):
        stack.pop()
        if tag == "box" and stack and stack[-1] == "image" and state["parts"]:
            parts = state["parts"]
            if len(parts) != N_POINTS:
                raise _fail(path, f"the box has {len(parts)} parts; expected {N_POINTS} (00 to 67)", state["box_line"])
            order = sorted(parts)
            points = np.array([parts[i][0] for i in order])
            file, size = state["image"]
            points = validate_points(points, path, size, line=[parts[i][1] for i in order])
            entries.append(LandmarkEntry(points, image=file, box=state["box"], image_size=size))

    parser.StartDoctypeDeclHandler = no_doctype
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except expat.ExpatError as e:
        raise _fail(path, f"invalid XML ({expat.errors.messages[e.code]}); expected {_XML_WHAT}", e.lineno) from None
    except (ValueError, LookupError) as e:
        # e.g. an unknown encoding in the XML declaration
        raise _fail(path, f"invalid XML ({str(e)[:80]}); expected {_XML_WHAT}", line()) from None
    return entries


def _int_box(path, k, e) -> tuple:
    if e.box is not None:
        try:
            box = np.asarray(e.box, dtype=np.float64)
        except (ValueError, TypeError):
            box = None
        if box is None or box.shape != (4,) or not np.isfinite(box).all():
            raise _fail(path, f"cannot write: entry {k} has box {e.box!r}; expected (left, top, right, bottom)")
        return tuple(int(v) for v in np.rint(box))
    lo = np.floor(e.points.min(axis=0)).astype(int)
    hi = np.ceil(e.points.max(axis=0)).astype(int)
    return (lo[0], lo[1], hi[0], hi[1])


def write_dlib_xml(path, entries, name="aamcore landmarks") -> Path:
    """Write entries as dlib imglab XML, one ``<image>`` per file name.

    Points are rounded to whole pixels because dlib reads nothing else.
    An entry without a box gets the bounding box of its points.

    Raises
    ------
    LandmarkFileError
        An entry has no ``image`` or bad points; nothing is written.
    """
    entries = _check_entries(path, entries)
    by_image: dict[str, list] = {}
    for k, e in enumerate(entries):
        if not e.image:
            raise _fail(path, f"cannot write: entry {k} has no image file name; dlib XML needs one")
        by_image.setdefault(e.image, []).append((k, e))
    out = [
        "<?xml version='1.0' encoding='UTF-8'?>",
        "<dataset>",
        f"<name>{_xml_text(name)}</name>",
        "<images>",
    ]
    # Imported here: xml.sax.saxutils imports urllib.request (http, ssl, email), ~30 ms of
    # every command's start-up for the one function that writes this format.
    from xml.sax.saxutils import quoteattr

    for image, items in by_image.items():
        size = next((e.image_size for _, e in items if e.image_size), None)
        dims = f" width='{int(size[0])}' height='{int(size[1])}'" if size else ""
        out.append(f"  <image file={quoteattr(image)}{dims}>")
        for k, e in items:
            left, top, right, bottom = _int_box(path, k, e)
            out.append(f"    <box top='{top}' left='{left}' width='{right - left + 1}' height='{bottom - top + 1}'>")
            xy = np.rint(e.points).astype(int)
            out += [f"      <part name='{i:02d}' x='{x}' y='{y}'/>" for i, (x, y) in enumerate(xy)]
            out.append("    </box>")
        out.append("  </image>")
    out += ["</images>", "</dataset>", ""]
    return atomic_write_text(path, "\n".join(out))


def _xml_text(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
