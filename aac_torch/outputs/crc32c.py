"""CRC-32C of TensorBoard's event records, in NumPy: the same checksums as TensorBoard's own, about 10 times faster.

Every record of an event file carries the masked CRC-32C of its bytes. Without TensorFlow, TensorBoard computes it in
pure Python, byte by byte (tensorboard.compat.tensorflow_stub.pywrap_tensorflow): for a 20 s WMR run's 2001 events of
scalars (1.4 MB) about 0.35 s of CPU, in the writer's thread, beside the simulation. Here the bytes go 256 at a time:
a CRC is linear over GF(2), so a block's part of it is the XOR of one precomputed table entry per byte (the entry of
that byte's value at that byte's place in the block), and the blocks are chained with four lookups each.
:func:`install` puts :func:`masked_crc32c` in TensorBoard's record writer; tests/test_overhead.py checks it gives
TensorBoard's checksums.
"""

from __future__ import annotations

import numpy as np

POLYNOMIAL = 0x82F63B78  # CRC-32C (Castagnoli), reflected
BLOCK = 256  # bytes per table lookup and XOR reduction
SHORT = 64  # fewer bytes than this go byte by byte (NumPy's fixed cost is larger)


def _byte_table() -> np.ndarray:
    table = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        table = np.where(table & 1, (table >> 1) ^ np.uint32(POLYNOMIAL), table >> 1).astype(np.uint32)
    return table


TABLE = _byte_table()
_TABLE_LIST = TABLE.tolist()


def _advance(state: np.ndarray) -> np.ndarray:
    """The CRC state after one zero byte: A(s) = table[s & 0xff] ^ (s >> 8), linear over GF(2)."""
    return TABLE[state & 0xFF] ^ (state >> 8)


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # PLACE[j, v]: byte v's part of the state at the end of a block when it stands at place j of the block
    place = np.empty((BLOCK, 256), dtype=np.uint32)
    place[-1] = TABLE
    for j in range(BLOCK - 2, -1, -1):
        place[j] = _advance(place[j + 1])
    # SKIP[m, v]: A^BLOCK of the state v << 8m, so A^BLOCK(s) = XOR over the four bytes of s
    skip = (np.arange(256, dtype=np.uint32)[None, :] << (np.arange(4, dtype=np.uint32)[:, None] * 8)).astype(np.uint32)
    for _ in range(BLOCK):
        skip = _advance(skip)
    # START[r]: A^r of the initial state 0xffffffff, for a first, partial block of r bytes
    start = np.empty(BLOCK + 1, dtype=np.uint32)
    start[0] = 0xFFFFFFFF
    for r in range(1, BLOCK + 1):
        start[r] = _advance(start[r - 1 : r])[0]
    return place, skip, start


PLACE, SKIP, START = _tables()
_SKIP = [row.tolist() for row in SKIP]


def crc32c(data: bytes) -> int:
    """The CRC-32C of ``data`` (initial value and final XOR 0xffffffff, as TensorBoard's ``crc32c``)."""
    if len(data) < SHORT:
        crc = 0xFFFFFFFF
        for byte in data:
            crc = _TABLE_LIST[(crc ^ byte) & 0xFF] ^ (crc >> 8)
        return crc ^ 0xFFFFFFFF
    values = np.frombuffer(data, dtype=np.uint8)
    head = len(values) % BLOCK
    crc = int(START[head])
    if head:
        crc ^= int(np.bitwise_xor.reduce(PLACE[np.arange(BLOCK - head, BLOCK), values[:head]]))
    blocks = values[head:].reshape(-1, BLOCK)
    if len(blocks):
        parts = np.bitwise_xor.reduce(PLACE[np.arange(BLOCK)[None, :], blocks], axis=1).tolist()
        skip0, skip1, skip2, skip3 = _SKIP
        for part in parts:
            crc = skip0[crc & 0xFF] ^ skip1[(crc >> 8) & 0xFF] ^ skip2[(crc >> 16) & 0xFF] ^ skip3[crc >> 24] ^ part
    return crc ^ 0xFFFFFFFF


def masked_crc32c(data: bytes) -> int:
    """TensorBoard's masked CRC-32C of a record's bytes."""
    x = crc32c(bytes(data))
    return (((x >> 15) | (x << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def install() -> bool:
    """Put :func:`masked_crc32c` in TensorBoard's record writer (where it is the pure-Python one); True if it is."""
    try:
        from tensorboard.summary.writer import record_writer  # noqa: PLC0415 - TensorBoard's, where it is used
    except ImportError:
        return False
    if getattr(record_writer, "masked_crc32c", None) is None:
        return False
    record_writer.masked_crc32c = masked_crc32c
    return True


def crc32c_rows(rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """The CRC-32C of each row of ``rows`` (N x L bytes, uint8): messages of one length that differ from the first
    only in ``columns``. A CRC is linear over GF(2) (the CRC of a ^ b is crc(a) ^ crc(b) with no initial value or
    final XOR), so each is the first row's CRC and the part of its bytes in those columns that differs: a table
    lookup per such byte, not per byte of the row."""
    count, length = rows.shape
    first = np.uint32(crc32c(rows[0].tobytes()))
    columns = np.unique(columns)
    if not len(columns):
        return np.full(count, first, dtype=np.uint32)
    places = columns + (-length) % BLOCK  # in the row padded in front to whole blocks: zeros there change nothing
    blocks = places // BLOCK
    values = PLACE[places % BLOCK, rows[:, columns] ^ rows[0, columns]]
    starts = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1]])
    parts = np.zeros((count, -(-length // BLOCK)), dtype=np.uint32)
    parts[:, blocks[starts]] = np.bitwise_xor.reduceat(values, starts, axis=1)
    crc = np.zeros(count, dtype=np.uint32)
    for part in parts.T:
        crc = SKIP[0][crc & 0xFF] ^ SKIP[1][(crc >> 8) & 0xFF] ^ SKIP[2][(crc >> 16) & 0xFF] ^ SKIP[3][crc >> 24] ^ part
    return crc ^ first


def masked_crc32c_rows(rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """:func:`masked_crc32c` of each row of :func:`crc32c_rows`."""
    x = crc32c_rows(rows, columns).astype(np.uint64)
    return ((((x >> 15) | (x << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF
