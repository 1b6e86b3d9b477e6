"""LZF compression (liblzf format) in pure Python and numpy.

PCL's ``binary_compressed`` PCD files hold one LZF block (Marc Lehmann's
liblzf, as vendored in PCL's ``lzf.cpp``).  The format is a sequence of
tokens; the three high bits of the control byte ``ctrl`` tell them apart:

* ``ctrl < 32``: a literal run of ``ctrl + 1`` bytes follows;
* otherwise a back-reference: length ``(ctrl >> 5) + 2`` (when the three
  bits are all ones, ``7 + 2`` plus one more length byte), and offset
  ``((ctrl & 0x1f) << 8 | next byte) + 1`` bytes back into the output.
  Lengths run from 3 to 264, offsets from 1 to 8192; a reference may overlap
  the bytes it produces (a run).

:func:`decompress` walks the tokens with ``bytearray`` slice copies (a long
NaN run of an organized cloud costs one step per 264 bytes, not per byte).
:func:`compress` finds, for every position, the latest earlier position with
the same three bytes by a stable sort (numpy), measures all match lengths at
once by comparing shifted arrays, and then walks greedily from match to match;
literal stretches between matches are emitted in 32-byte pieces without a
per-byte Python loop.  Its output is valid liblzf input (PCL reads it).

Examples
--------
>>> from perception.lzf import compress, decompress
>>> data = b"wreath " * 100
>>> packed = compress(data)
>>> len(packed) < len(data), decompress(packed, len(data)) == data
(True, True)
"""
from __future__ import annotations

import numpy as np

__all__ = ["compress", "decompress", "LZFError", "MAX_OFFSET", "MAX_LENGTH"]

#: Largest back-reference distance of the format, bytes.
MAX_OFFSET = 8192
#: Longest back-reference of the format, bytes.
MAX_LENGTH = 264
_MAX_LITERAL = 32


class LZFError(ValueError):
    """The LZF block is corrupt or does not decompress to the expected size.

    :mod:`perception.io` turns this into a :class:`~perception.errors.ScanFormatError`
    that names the file.
    """


def decompress(data: bytes, expected_size: int | None = None) -> bytes:
    """Decompress one LZF block.

    Parameters
    ----------
    data : bytes-like
        The compressed block.
    expected_size : int, optional
        The size the output must have (PCD stores it in its header).  The
        output is checked against it and never allowed to grow past it.

    Returns
    -------
    bytes
        The decompressed data.

    Raises
    ------
    LZFError
        On a truncated block, a back-reference before the start of the
        output, or an output of another size than ``expected_size``.
    """
    src = bytes(data)
    n = len(src)
    limit = -1 if expected_size is None else int(expected_size)
    if expected_size is not None and limit < 0:
        raise LZFError(f"negative expected size {limit}")
    out = bytearray()
    ip = op = 0
    try:
        while ip < n:
            ctrl = src[ip]
            ip += 1
            if ctrl < 32:  # literal run of ctrl + 1 bytes
                ctrl += 1
                out += src[ip:ip + ctrl]
                ip += ctrl
                op += ctrl
            else:  # back-reference
                length = ctrl >> 5
                if length == 7:
                    length += src[ip]
                    ip += 1
                length += 2
                ref = op - ((ctrl & 0x1F) << 8) - src[ip] - 1
                ip += 1
                if ref < 0:
                    raise LZFError(f"back-reference to {-ref} bytes before the start of "
                                   f"the output")
                if op - ref >= length:
                    out += out[ref:ref + length]
                else:  # overlapping: the last op - ref bytes repeat
                    pattern = out[ref:]
                    out += (pattern * (length // len(pattern) + 1))[:length]
                op += length
            if op > limit >= 0:
                raise LZFError(f"output grows past the expected {limit} bytes")
    except IndexError:
        raise LZFError("block ends inside a back-reference") from None
    if ip > n:
        raise LZFError(f"literal run passes the end of the block ({n} bytes)")
    if limit >= 0 and op != limit:
        raise LZFError(f"decompressed to {op} bytes, expected {limit}")
    return bytes(out)


def _match_lengths(buf: np.ndarray, pos: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Common-prefix lengths of ``buf[pos:]`` and ``buf[ref:]``, capped at MAX_LENGTH.

    ``pos`` is sorted and the first three bytes of every pair are known to
    agree.  Consecutive candidates on one diagonal (``pos + 1`` referring to
    ``ref + 1``) form a chain whose lengths differ by one, so only the chain
    ends are measured (vectorised, one byte per pass over the still-matching
    ends) and the rest follow from them.
    """
    n = buf.size
    m = pos.size
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    cont = np.zeros(m, dtype=bool)  # candidate i continues into candidate i + 1
    cont[:-1] = (pos[1:] == pos[:-1] + 1) & (ref[1:] == ref[:-1] + 1)
    ends = np.flatnonzero(~cont)
    length_end = np.full(ends.size, 3, dtype=np.int64)
    active = np.arange(ends.size)
    pe, re_ = pos[ends], ref[ends]
    for k in range(3, MAX_LENGTH):
        p = pe[active] + k
        ok = p < n
        active, p = active[ok], p[ok]
        if active.size == 0:
            break
        active = active[buf[p] == buf[re_[active] + k]]
        if active.size == 0:
            break
        length_end[active] += 1
    chain = np.zeros(m, dtype=np.int64)  # index into ends of each candidate's chain end
    chain[1:] = np.cumsum(~cont[:-1])
    length = length_end[chain] + (pos[ends][chain] - pos)
    return np.minimum(length, MAX_LENGTH)


def compress(data: bytes, min_match: int = 4) -> bytes:
    """Compress bytes into one LZF block (liblzf-compatible).

    Parameters
    ----------
    data : bytes-like
        The data to compress.

    Returns
    -------
    bytes
        The LZF block; :func:`decompress` restores ``data`` from it.  For
        incompressible data it is at most ``len(data) + len(data) // 32 + 1``
        bytes long.
    """
    raw = bytes(data)
    n = len(raw)
    if n == 0:
        return b""
    buf = np.frombuffer(raw, dtype=np.uint8)
    pos = np.zeros(0, dtype=np.int64)
    ref = np.zeros(0, dtype=np.int64)
    if n >= 3:
        # stable sort by the 3-byte key as two radix passes (16-bit low part, then 8-bit
        # high part): equal keys stay in position order, so each one's predecessor in the
        # sorted order is its latest earlier occurrence
        low = (buf[1:-1].astype(np.uint16) << 8) | buf[2:]
        order = np.argsort(low, kind="stable")
        order = order[np.argsort(buf[:-2][order], kind="stable")]
        b = buf.astype(np.int32)
        key = (b[:-2] << 16) | (b[1:-1] << 8) | b[2:]
        ks = key[order]
        same = ks[1:] == ks[:-1]
        prev = np.full(key.size, -1, dtype=np.int64)
        prev[order[1:][same]] = order[:-1][same]
        pos = np.flatnonzero((prev >= 0) & (np.arange(key.size) - prev <= MAX_OFFSET))
        ref = prev[pos]
    min_len = max(3, int(min_match))
    if min_len > 3 and pos.size:
        # a pair whose 4th byte differs is a length-3 match: drop it before measuring
        # (it never continues another pair's diagonal, so the chains stay intact)
        ok = pos + 3 < n
        ok[ok] = buf[pos[ok] + 3] == buf[ref[ok] + 3]
        pos, ref = pos[ok], ref[ok]
    lengths = _match_lengths(buf, pos, ref)
    use = lengths >= min_len
    pos, ref, lengths = pos[use], ref[use], lengths[use]

    # greedy parse: take the first match at or after the cursor, jump past it
    m = pos.size
    nxt = np.searchsorted(pos, pos + lengths).tolist()  # first candidate past each match
    chosen = []
    j = 0
    while j < m:
        chosen.append(j)
        j = nxt[j]
    sel = np.asarray(chosen, dtype=np.int64)
    return _assemble(buf, pos[sel], ref[sel], lengths[sel])


def _assemble(buf: np.ndarray, c: np.ndarray, r: np.ndarray, length: np.ndarray) -> bytes:
    """Write the LZF tokens for matches at ``c`` (from ``r``, ``length`` bytes), literals between.

    Vectorised: every literal stretch is cut into runs of at most 32 bytes,
    each behind its control byte, and followed by its match token (2 bytes,
    or 3 for lengths of 9 and more).
    """
    n = buf.size
    starts = np.concatenate(([0], c + length))          # literal stretches [starts, ends)
    ends = np.concatenate((c, [n]))
    lit = ends - starts
    chunks = (lit + _MAX_LITERAL - 1) // _MAX_LITERAL
    tok = np.concatenate((np.where(length - 2 < 7, 2, 3), [0]))
    seg = lit + chunks + tok
    seg_start = np.concatenate(([0], np.cumsum(seg)[:-1]))
    out = np.empty(int(seg.sum()), dtype=np.uint8)
    # literal bytes: byte t of stretch s lands after t // 32 + 1 control bytes
    total_lit = int(lit.sum())
    if total_lit:
        sid = np.repeat(np.arange(lit.size), lit)
        first = np.concatenate(([0], np.cumsum(lit)[:-1]))
        t = np.arange(total_lit) - first[sid]
        out[seg_start[sid] + t + t // _MAX_LITERAL + 1] = buf[starts[sid] + t]
        # control bytes: chunk q of stretch s
        cid = np.repeat(np.arange(lit.size), chunks)
        cfirst = np.concatenate(([0], np.cumsum(chunks)[:-1]))
        q = np.arange(int(chunks.sum())) - cfirst[cid]
        run = np.minimum(_MAX_LITERAL, lit[cid] - q * _MAX_LITERAL)
        out[seg_start[cid] + q * (_MAX_LITERAL + 1)] = run - 1
    # match tokens
    if c.size:
        at = seg_start[:-1] + lit[:-1] + chunks[:-1]
        off = c - r - 1
        enc = length - 2
        short = enc < 7
        out[at] = np.where(short, enc << 5, 7 << 5) | (off >> 8)
        out[at[short] + 1] = off[short] & 0xFF
        out[at[~short] + 1] = enc[~short] - 7
        out[at[~short] + 2] = off[~short] & 0xFF
    return out.tobytes()
