"""The file ``jgsmc export`` writes, and its loader; this file imports only the
standard library and JAX, so it can be copied into a program without jgsmc.

Layout: the line ``JGSMC-EXPORT\\n``, an 8-byte little-endian header length, a
UTF-8 JSON header, then the serialized ``jax.export`` functions one after the
other at the offsets the header gives. The header carries ``format`` (this
file's ``FORMAT``), ``platform``, ``dtype``, the joint count ``n``, the
controller-state size ``m``, and per function its argument and result shapes:

    controller(t (), q (n,), dq (n,), s (m,)) -> (tau (n,), ds/dt (m,))
    init(q0 (n,), dq0 (n,)) -> s (m,)

``s`` is the law's own state flattened (GSMC's auxiliary arm; empty for a
stateless law); integrate ``ds/dt`` alongside the arm as the simulator does.
"""

from __future__ import annotations

import json
import struct

MAGIC = b"JGSMC-EXPORT\n"
FORMAT = 1


def write(header: dict, blobs: dict) -> bytes:
    """The file's bytes for ``header`` and ``{name: serialized function}``."""
    header = dict(header, format=FORMAT, functions=dict(header["functions"]))
    offset = 0
    for name, blob in blobs.items():
        header["functions"][name] = dict(header["functions"][name], offset=offset, size=len(blob))
        offset += len(blob)
    text = json.dumps(header, sort_keys=True).encode()
    return MAGIC + struct.pack("<Q", len(text)) + text + b"".join(blobs.values())


def read_header(data: bytes) -> tuple[dict, int]:
    """(the header, where the functions start) of a file's bytes; ``ValueError``
    in one line for a file that is not one."""
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 8:
        raise ValueError("not a jgsmc export file (no JGSMC-EXPORT header)")
    start = len(MAGIC) + 8
    (size,) = struct.unpack("<Q", data[len(MAGIC) : start])
    try:
        header = json.loads(data[start : start + size])
    except ValueError:
        raise ValueError("a damaged jgsmc export file (its header is not JSON)") from None
    if header.get("format") != FORMAT:
        raise ValueError(
            f"jgsmc export format {header.get('format')!r}; this loader reads {FORMAT}"
        )
    return header, start + size


def load(data: bytes) -> tuple[dict, dict]:
    """(the header, ``{name: callable}``) of an export file's bytes
    (``open(path, "rb").read()``), refused in one ``ValueError`` line if it is
    not one or was compiled for another platform."""
    import jax

    header, body = read_header(data)
    here = jax.default_backend()
    if header["platform"] != here:
        raise ValueError(f"compiled for {header['platform']}, this process runs on {here}")
    functions = {}
    for name, spec in header["functions"].items():
        start = body + spec["offset"]
        blob = data[start : start + spec["size"]]
        if len(blob) != spec["size"]:
            raise ValueError(f"a truncated jgsmc export file (function {name!r})")
        functions[name] = jax.export.deserialize(bytearray(blob)).call
    return header, functions
