"""Bulk framing of MAVLink telemetry logs (.tlog): numpy over the whole file, no call per message.

A tlog is a sequence of records, each an 8-byte big-endian µs timestamp followed by one raw
MAVLink packet (v1: STX 0xFE, 6 header bytes; v2: STX 0xFD, 10 header bytes, 13 more for a
signature when incompat flag 0x01 is set; both end in a 2-byte X.25 / MCRF4XX CRC seeded with
the message's CRC extra).  Framing here works in four array passes:

1. every STX byte (0xFE/0xFD) at offset >= 8 is a candidate; its frame size follows from its
   length byte (and flags), all candidates at once;
2. the CRC of every candidate is computed column by column (byte k of every frame in one numpy
   step, candidates sorted by length so the frames still running are a prefix), then the CRC extra
   of the candidate's message id (pymavlink's ``mavlink_map[id].crc_extra``) is folded in and the
   result compared with the frame's two CRC bytes;
3. candidates with a valid CRC that do not overlap an earlier accepted record are the frames
   (a false match inside a payload has odds 1/65536 and loses to the frame around it);
4. the bytes no accepted record covers are the skips; inside them, records whose header reads
   like a frame but whose CRC fails are the bad packets (with their ids), and a frame running
   past the end of the file is the truncated last frame.

Nothing depends on the timestamps, so a bogus timestamp cannot make framing skip good frames
(pymavlink's reader scans for a plausible timestamp instead and can lose the rest of a file).
Payloads are decoded per message type with numpy structured dtypes built from pymavlink's own
``unpacker`` formats and ``ordered_fieldnames``: no message layout is written by hand here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from eigenquad_core.link import mavlink as dialect  # the links' dialect: ardupilotmega

STX_V1, STX_V2 = 0xFE, 0xFD
HEADER_V1, HEADER_V2 = 6, 10
SIGNATURE = 13  # bytes appended to a signed MAVLink 2 frame
STAMP = 8  # bytes of the big-endian µs timestamp before every tlog packet

# CRC extra per message id (0..2**24-1 would be large: ids above 65535 are not in any dialect).
_MAX_ID = max(dialect.mavlink_map) + 1
_CRC_EXTRA = np.zeros(_MAX_ID, dtype=np.uint16)
_KNOWN = np.zeros(_MAX_ID, dtype=bool)
for _id, _cls in dialect.mavlink_map.items():
    _CRC_EXTRA[_id] = _cls.crc_extra
    _KNOWN[_id] = True

_NP_CODE = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1",
            "b": "i1", "f": "<f4", "d": "<f8", "c": "S1"}


@dataclass
class Frames:
    """The frames of one tlog, as arrays in file order (length N = number of valid frames).

    Attributes
    ----------
    data : numpy.ndarray
        The whole file, uint8.
    start : numpy.ndarray
        Offset of each frame's STX byte (int64).
    size : numpy.ndarray
        Frame length in bytes, header to CRC (and signature) inclusive (int64).
    version : numpy.ndarray
        1 or 2 (uint8).
    msgid, sysid, compid, seq : numpy.ndarray
        Header fields (int64, uint8, uint8, uint8).
    stamp_us : numpy.ndarray
        The record's timestamp as written, µs since the Unix epoch (int64).
    bad_ids : dict
        Message id -> number of packets that failed CRC (or have an id no dialect knows).
    skipped_bytes : int
        Bytes covered by no valid record (bad packets included).
    skips : list of tuple
        ``(offset, length)`` of every skipped span.
    truncated : tuple or None
        ``(offset, msgid, have, need)`` when the last frame runs past the end of the file.
    duplicates : int
        Records that repeat the record before them byte for byte (a duplicated write), dropped.
    dup_spans : tuple of numpy.ndarray or None
        Byte spans ``(lo, hi)`` of the dropped duplicates.
    """

    data: np.ndarray
    start: np.ndarray
    size: np.ndarray
    version: np.ndarray
    msgid: np.ndarray
    sysid: np.ndarray
    compid: np.ndarray
    seq: np.ndarray
    stamp_us: np.ndarray
    bad_ids: dict = field(default_factory=dict)
    skipped_bytes: int = 0
    skips: list = field(default_factory=list)
    truncated: tuple | None = None
    duplicates: int = 0
    dup_spans: tuple | None = None  # (lo, hi) byte spans of the dropped duplicate records

    @property
    def bad_packets(self) -> int:
        """Number of packets that failed CRC."""
        return sum(self.bad_ids.values())

    def payloads(self, index: np.ndarray, width: int) -> np.ndarray:
        """Payload bytes of the frames ``index``, zero-padded or cut to ``width`` columns.

        Parameters
        ----------
        index : numpy.ndarray
            Frame numbers (into this object's arrays).
        width : int
            Columns wanted: the message's full wire length (MAVLink 2 drops trailing zeros).

        Returns
        -------
        numpy.ndarray
            ``(len(index), width)`` uint8.
        """
        header = np.where(self.version[index] == 2, HEADER_V2, HEADER_V1)
        first = self.start[index] + header
        length = self.data[self.start[index] + 1].astype(np.int64)
        cols = np.arange(width)
        pos = first[:, None] + cols[None, :]
        inside = cols[None, :] < length[:, None]
        return np.where(inside, self.data[np.minimum(pos, len(self.data) - 1)], 0).astype(np.uint8)

    def raw(self, i: int) -> bytes:
        """The packet bytes of frame ``i`` (for re-broadcasting)."""
        s = int(self.start[i])
        return self.data[s:s + int(self.size[i])].tobytes()


def _crc_step(crc, byte):
    """One byte of the X.25 / MCRF4XX CRC (pymavlink's x25crc.accumulate); ints or uint32 arrays."""
    tmp = (byte ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


# The step above depends on (crc ^ byte) & 0xFF alone, then on crc >> 8: one table lookup a byte.
_CRC_TABLE = _crc_step(np.zeros(256, dtype=np.uint32), np.arange(256, dtype=np.uint32)).astype(
    np.uint16)


def _crc(data: np.ndarray, first: np.ndarray, count: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """CRC of ``data[first:first+count]`` then one ``extra`` byte, for every frame at once."""
    if len(first) == 0:
        return np.zeros(0, dtype=np.uint32)
    order = np.argsort(-count, kind="stable")
    first_s, count_s = first[order], count[order]
    crc = np.full(len(first), 0xFFFF, dtype=np.uint16)
    # count_s is descending: the frames still running at byte k are the first alive[k] entries
    alive = np.searchsorted(-count_s, -np.arange(int(count_s[0])), side="left")
    data16 = data.astype(np.uint16)
    for k, n_k in enumerate(alive.tolist()):
        c = crc[:n_k]
        crc[:n_k] = (c >> 8) ^ _CRC_TABLE[(c ^ data16[first_s[:n_k] + k]) & 0xFF]
    crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ extra[order].astype(np.uint16)) & 0xFF]
    out = np.empty_like(crc)
    out[order] = crc
    return out.astype(np.uint32)


def _candidates(data: np.ndarray):
    """Every STX at offset >= 8 whose frame fits in the file: start, size, version, msgid."""
    n = len(data)
    start = np.flatnonzero((data == STX_V1) | (data == STX_V2))
    start = start[(start >= STAMP) & (start + HEADER_V1 + 2 <= n)]
    v2 = data[start] == STX_V2
    length = data[start + 1].astype(np.int64)
    signed = np.zeros(len(start), dtype=bool)
    ok2 = v2 & (start + HEADER_V2 <= n)
    signed[ok2] = (data[start[ok2] + 2] & 0x01) != 0
    size = np.where(v2, HEADER_V2, HEADER_V1) + length + 2 + np.where(signed, SIGNATURE, 0)
    msgid = np.zeros(len(start), dtype=np.int64)
    v1 = ~v2
    msgid[v1] = data[start[v1] + 5]
    idx = start[ok2]
    msgid[ok2] = (data[idx + 7].astype(np.int64) | (data[idx + 8].astype(np.int64) << 8)
                  | (data[idx + 9].astype(np.int64) << 16))
    return start, size, v2, length, signed, msgid


def frame_file(data: bytes | np.ndarray) -> Frames:
    """Find every valid MAVLink frame of a tlog and account for every byte that is not one.

    Parameters
    ----------
    data : bytes or numpy.ndarray
        The whole file.

    Returns
    -------
    Frames
        Valid frames in file order, bad packets per id, skipped spans, truncated last frame.
    """
    data = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray) else data
    n = len(data)
    start, size, v2, length, signed, msgid = _candidates(data)
    fits = start + size <= n
    header = np.where(v2, HEADER_V2, HEADER_V1)
    known = np.zeros(len(start), dtype=bool)
    in_range = msgid < _MAX_ID
    known[in_range] = _KNOWN[msgid[in_range]]
    check = fits & known
    # Stage 1: candidates whose end is where another candidate's record starts (or the file
    # ends): nearly every real frame, few false ones.  Stage 2: the rest, only where stage 1
    # left bytes uncovered (a frame before damage is not linked to the next one).
    nxt = start + size + STAMP
    at = np.searchsorted(start, nxt).clip(0, max(len(start) - 1, 0))
    linked = (start[at] == nxt) | (start + size == n) if len(start) else np.zeros(0, bool)
    good = _crc_ok(data, start, length, header, msgid, check & linked)
    sel = np.flatnonzero(good)[_non_overlapping(start[good] - STAMP, start[good] + size[good])]
    rest = check & ~linked & ~_covered(start, start[sel] - STAMP, start[sel] + size[sel])
    if rest.any():
        good |= _crc_ok(data, start, length, header, msgid, rest)
        sel = np.flatnonzero(good)[_non_overlapping(start[good] - STAMP,
                                                    start[good] + size[good])]
    frames = _make_frames(data, start[sel], size[sel], v2[sel], msgid[sel])
    _dedupe(frames)
    _account_gaps(frames, data, start, size, v2, msgid, fits)
    return frames


def _crc_ok(data, start, length, header, msgid, pick) -> np.ndarray:
    """Mask (over all candidates) of the candidates ``pick`` whose CRC matches."""
    c_start, c_len, c_id = start[pick], length[pick], msgid[pick]
    crc_end = c_start + header[pick] + c_len
    crc = _crc(data, c_start + 1, header[pick] - 1 + c_len, _CRC_EXTRA[c_id])
    wire = data[crc_end].astype(np.uint32) | (data[crc_end + 1].astype(np.uint32) << 8)
    good = np.zeros(len(start), dtype=bool)
    good[np.flatnonzero(pick)[crc == wire]] = True
    return good


def _covered(pos, lo, hi) -> np.ndarray:
    """Mask: positions inside one of the sorted, disjoint spans [lo, hi)."""
    if len(lo) == 0:
        return np.zeros(len(pos), dtype=bool)
    i = np.searchsorted(lo, pos, side="right") - 1
    return (i >= 0) & (pos < hi[np.maximum(i, 0)])


def _non_overlapping(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of the records kept left to right when each must start at or after the last end."""
    keep = np.ones(len(lo), dtype=bool)
    if len(lo) < 2:
        return keep
    # Drop records overlapping a kept earlier one, until nothing changes: each round settles one
    # level of a chain of overlaps, and false CRC matches (1 in 65536) make chains short.
    for _ in range(16):
        ends = np.where(keep, hi, -1)
        prev_end = np.concatenate(([-1], np.maximum.accumulate(ends)[:-1]))
        new = lo >= prev_end
        if np.array_equal(new, keep):
            return keep
        keep = new
    keep[:] = False  # a long chain: settle it greedily in Python
    end = -1
    for i in range(len(lo)):
        if lo[i] >= end:
            keep[i], end = True, hi[i]
    return keep


def _make_frames(data, start, size, v2, msgid) -> Frames:
    version = np.where(v2, 2, 1).astype(np.uint8)
    sysid = np.where(v2, data[np.minimum(start + 5, len(data) - 1)], data[start + 3])
    compid = np.where(v2, data[np.minimum(start + 6, len(data) - 1)], data[start + 4])
    seq = np.where(v2, data[np.minimum(start + 4, len(data) - 1)], data[start + 2])
    stamp_pos = (start - STAMP)[:, None] + np.arange(STAMP)[None, :]
    stamp = data[stamp_pos].copy().view(">u8").ravel().astype(np.int64) if len(start) else \
        np.zeros(0, dtype=np.int64)
    return Frames(data, start.astype(np.int64), size.astype(np.int64), version,
                  msgid.astype(np.int64), sysid.astype(np.uint8), compid.astype(np.uint8),
                  seq.astype(np.uint8), stamp)


def _dedupe(f: Frames) -> None:
    """Drop records identical (timestamp and packet) to the record right before them."""
    if len(f.start) < 2:
        return
    same = ((f.stamp_us[1:] == f.stamp_us[:-1]) & (f.msgid[1:] == f.msgid[:-1])
            & (f.seq[1:] == f.seq[:-1]) & (f.size[1:] == f.size[:-1])
            & (f.sysid[1:] == f.sysid[:-1]) & (f.compid[1:] == f.compid[:-1]))
    cand = np.flatnonzero(same) + 1
    dup = [i for i in cand if f.raw(i) == f.raw(i - 1)]
    if not dup:
        return
    keep = np.ones(len(f.start), dtype=bool)
    keep[dup] = False
    f.duplicates = len(dup)
    f.dup_spans = (f.start[dup] - STAMP, f.start[dup] + f.size[dup])  # read, not skipped
    for name in ("start", "size", "version", "msgid", "sysid", "compid", "seq", "stamp_us"):
        setattr(f, name, getattr(f, name)[keep])


def _account_gaps(f: Frames, data, start, size, v2, msgid, fits) -> None:
    """Fill skipped_bytes, skips, bad_ids and truncated from the bytes between valid records."""
    n = len(data)
    lo = f.start - STAMP
    hi = f.start + f.size
    if f.dup_spans is not None:  # dropped duplicates were read too: their bytes are covered
        order = np.argsort(np.concatenate((lo, f.dup_spans[0])), kind="stable")
        lo = np.concatenate((lo, f.dup_spans[0]))[order]
        hi = np.concatenate((hi, f.dup_spans[1]))[order]
    covered_end = np.concatenate(([0], hi))
    covered_start = np.concatenate((lo, [n]))
    # duplicates dropped above are covered too: their bytes were read, not skipped
    gaps = np.flatnonzero(covered_start > covered_end)
    # the candidates in the gaps, by position (a few: the gaps are the damage)
    in_gap = ~_covered(start, lo, hi)
    by_pos = dict(zip(start[in_gap].tolist(), np.flatnonzero(in_gap).tolist()))
    candidate_at = by_pos.get

    for g in gaps:
        a, b = int(covered_end[g]), int(covered_start[g])
        f.skips.append((a, b - a))
        f.skipped_bytes += b - a
        pos = a + STAMP
        # records that look like frames: bad packets, or the cut last one
        while (i := candidate_at(pos)) is not None:
            if not fits[i]:
                f.truncated = (pos, int(msgid[i]), n - pos, int(size[i]))
                break
            if pos + size[i] > b:
                break
            f.bad_ids[int(msgid[i])] = f.bad_ids.get(int(msgid[i]), 0) + 1
            pos += int(size[i]) + STAMP


def _dtype(cls) -> np.dtype:
    """numpy structured dtype of a message's wire layout, from pymavlink's struct format."""
    codes = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    fields = []
    for name, (count, code) in zip(cls.ordered_fieldnames, codes):
        count = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{count}"))
        elif count > 1:
            fields.append((name, _NP_CODE[code], (count,)))
        else:
            fields.append((name, _NP_CODE[code]))
    return np.dtype(fields)


def message_class(msgid: int):
    """pymavlink's class for a message id (ardupilotmega dialect, which includes common).

    Parameters
    ----------
    msgid : int
        MAVLink message id.

    Returns
    -------
    type or None
        The ``MAVLink_*_message`` class, None for an id the dialect does not know.
    """
    return dialect.mavlink_map.get(int(msgid))


def decode(frames: Frames, index: np.ndarray, msgid: int) -> dict:
    """Decode the payloads of frames ``index`` (all of message ``msgid``) into field arrays.

    Parameters
    ----------
    frames : Frames
        The framed file.
    index : numpy.ndarray
        Frame numbers, all of message ``msgid``.
    msgid : int
        Their message id.

    Returns
    -------
    dict
        Field name -> numpy array (length ``len(index)``, arrays fields as 2-D), in the units on
        the wire (MAVLink's scaled integers are converted by the caller, once).
    """
    cls = message_class(msgid)
    dt = _dtype(cls)
    rows = frames.payloads(index, dt.itemsize)
    rec = np.ascontiguousarray(rows).view(dt).ravel()
    return {name: rec[name] for name in dt.names}
