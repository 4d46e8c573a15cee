"""The files a character file reads besides itself, so that their bytes are part of its hash.

A file plug's hash covers the file it names (``rigraph.hashing.file_digest``); a ``.gltf`` also
reads its external buffers and images, and a USD layer its sublayers, references and payloads.
The node library registers these finders with ``rigraph.hashing.register_file_dependencies``:
editing a ``.bin`` beside a ``.gltf`` then misses the caches as editing the ``.gltf`` does.
Each finder reads only what names the other files (the JSON, the layer's composition arcs) and
never fails: a file it cannot read is hashed as it is, and its reader reports the problem.
"""
from __future__ import annotations

import contextlib
import json
import os
import struct
import urllib.parse
from pathlib import Path

from rigraph.hashing import FolderListing, SearchedName

#: Files larger than this are not opened to look for the files they name (their bytes are
#: still hashed): JSON of that size is not a character file.
_MAX_JSON = 64 << 20


def gltf_dependencies(path) -> list[str]:
    """The external buffers and images a .gltf or .glb names by relative or absolute path."""
    path = Path(path)
    if path.stat().st_size > _MAX_JSON * 4:
        return []
    data = path.read_bytes()
    if data[:4] == b"glTF":
        if len(data) < 20:
            return []
        length, kind = struct.unpack_from("<II", data, 12)
        if kind != 0x4E4F534A:
            return []
        text = data[20:20 + length]
    else:
        text = data
    if len(text) > _MAX_JSON:
        return []
    document = json.loads(text)
    found = []
    for group in ("buffers", "images"):
        for item in document.get(group) or []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri and not uri.startswith("data:") and ":" not in uri.split("/")[0]:
                found.append(str(path.parent / urllib.parse.unquote(uri)))
    return found


def usd_dependencies(path) -> list[str]:
    """The layers and assets a USD layer's sublayers, references, payloads and value clips
    (their asset paths, manifests and templates' files) name, read from its
    bytes now: opened as an anonymous copy, since Sdf's registry hands back a layer of its
    earlier bytes while anything in the process still holds one (a cached stage). Each is
    anchored at the layer (absolute), but for a bare name that is not beside it: that one is a
    :class:`rigraph.hashing.SearchedName`, looked up as Ar's default resolver does (beside the
    layer, in the working folder, the root file's folder, then ``PXR_AR_DEFAULT_SEARCH_PATH``)."""
    from pxr import Ar

    path = os.fspath(path)
    with layer_of_bytes_now(path) as (layer, data):
        if layer is None:
            return []
        named = list(layer.GetCompositionAssetDependencies()) + _clip_assets(layer, data, path)
    resolver = Ar.GetResolver()
    anchor = Ar.ResolvedPath(os.path.abspath(path))
    found: dict[str, None] = {}  # (ordered, and a set: a template names thousands of files)
    beside = os.path.dirname(os.path.abspath(path))
    for asset in named:
        if isinstance(asset, FolderListing):
            found.setdefault(asset)
        elif asset:
            identifier = resolver.CreateIdentifier(asset, anchor)
            if not os.path.isabs(identifier):  # a bare name not beside the layer: Ar looks there first
                identifier = SearchedName(identifier, before=[beside], after=_default_search_path())
            found.setdefault(identifier)
    return list(found)


def _default_search_path() -> list[str]:
    """The folders Ar's default resolver searches after the root layer's (``PXR_AR_DEFAULT_SEARCH_PATH``)."""
    return [folder for folder in os.environ.get("PXR_AR_DEFAULT_SEARCH_PATH", "").split(os.pathsep) if folder]


@contextlib.contextmanager
def layer_of_bytes_now(path):
    """``(layer, data)``: an anonymous layer of the bytes of the USD file at ``path`` now, and
    those bytes; ``(None, None)`` where it cannot be read or parsed. A text layer is parsed
    from the bytes read: Sdf maps the files it reads into memory, and a file saved in place
    (truncated, then written, as many editors save) while mapped kills the process with
    SIGBUS, while plain reads only see short or new bytes. A binary one is opened from the
    file, read with pread (``USDC_USE_PREAD``, set by :mod:`nodes.io`), which fails the same way."""
    from pxr import Sdf

    try:
        data = Path(path).read_bytes()
    except OSError:
        yield None, None
        return
    layer = None
    try:
        if data.startswith(b"#usda"):
            layer = Sdf.Layer.CreateAnonymous(".usda")
            if not layer.ImportFromString(data.decode("utf-8", "surrogateescape")):
                layer = None
        else:
            layer = Sdf.Layer.OpenAsAnonymous(os.fspath(path))
    except Exception:
        layer = None
    yield layer, data


def _clip_assets(layer, data: bytes, path) -> list[str]:
    """The asset paths of the value clips that ``layer``'s prims (variants' included) name, as
    authored: each clip set's ``assetPaths`` and ``manifestAssetPath``, and what its
    ``templateAssetPath`` names (:func:`_template_clip_paths`, beside ``path``, the layer's
    file). A text layer (``data``, its bytes) without the word is not walked: the walk visits
    every spec in Python (0.45 s for 100k prims)."""
    from pxr import Sdf

    if data.startswith(b"#usda ") and b"clips" not in data:
        return []
    named = []

    def visit(spec_path):
        if not (spec_path.IsPrimPath() or spec_path.IsPrimVariantSelectionPath()):
            return
        spec = layer.GetPrimAtPath(spec_path)
        if spec is None or not spec.HasInfo("clips"):
            return
        for clip_set in dict(spec.GetInfo("clips")).values():
            if not isinstance(clip_set, dict):
                continue
            assets = list(clip_set.get("assetPaths") or []) + [clip_set.get("manifestAssetPath")]
            named.extend(a.path for a in assets if isinstance(a, Sdf.AssetPath) and a.path)
            named.extend(_template_clip_paths(clip_set, os.path.dirname(os.path.abspath(path))))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return named


def _template_clip_paths(clip_set, layer_folder) -> list:
    """What a clip set's ``templateAssetPath`` (``./cache.###.usd``) makes its stage read, as
    a :class:`rigraph.hashing.FolderListing` of the folder it names: the files there whose
    names match the pattern with a signed number, with or without decimals, where the ``#``
    run is (what USD composes are some of those, whatever its number formatting). Whatever
    their times: a stronger layer may set the template's start and end times, which this
    layer cannot see. A folder named without ``./``, ``../`` or ``/`` is searched as a bare
    name is (beside the layer first). None without a template."""
    import re

    template = clip_set.get("templateAssetPath")
    if not isinstance(template, str) or not template:
        return []
    folder, name = os.path.split(template)
    run = None
    for run in re.finditer(r"#+(?:\.#+)?", name):
        pass  # the last run is the time's
    if run is None:
        return []
    pattern = re.escape(name[:run.start()]) + r"-?\d+(?:\.\d+)?" + re.escape(name[run.end():])
    if os.path.isabs(folder) or folder.startswith(("./", "../")) or folder in (".", ".."):
        return [FolderListing(os.path.normpath(os.path.join(layer_folder, folder)), pattern)]
    return [FolderListing(folder or ".", pattern, before=[layer_folder], after=_default_search_path())]
