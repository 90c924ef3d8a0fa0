"""Rows read back from a damaged SQLite file, page by page (SQLite's file format, section 1.6
and 2 of its documentation): every table-leaf cell whose payload and overflow chain are intact,
from the database file and from its write-ahead log. SQLite cannot open a file that a crash or a
copy cut short (its schema then points past the end), but the rows on the pages left are intact
and each one says what it holds. The caller checks every row it keeps (the results store
re-derives each unit's identity from its stored request).
"""
from __future__ import annotations

import struct
from pathlib import Path


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = 0
    for n in range(9):
        if i + n >= len(buf):
            raise ValueError("a varint past the end")
        b = buf[i + n]
        if n == 8:
            return (value << 8) | b, i + 9
        value = (value << 7) | (b & 0x7F)
        if not b & 0x80:
            return value, i + n + 1
    raise ValueError("a bad varint")


def _record(payload: bytes) -> list:
    header_size, i = _varint(payload, 0)
    if not 0 < header_size <= len(payload):
        raise ValueError("a bad record header")
    types = []
    while i < header_size:
        t, i = _varint(payload, i)
        types.append(t)
    values, j = [], header_size
    for t in types:
        if t == 0:
            values.append(None)
        elif 1 <= t <= 6:
            n = (1, 2, 3, 4, 6, 8)[t - 1]
            values.append(int.from_bytes(payload[j:j + n], "big", signed=True))
            j += n
        elif t == 7:
            values.append(struct.unpack(">d", payload[j:j + 8])[0])
            j += 8
        elif t in (8, 9):
            values.append(t - 8)
        elif t >= 12:
            n = (t - 12) // 2
            raw = payload[j:j + n]
            values.append(raw.decode("utf-8") if t % 2 else raw)
            j += n
        else:
            raise ValueError("a reserved serial type")
        if j > len(payload):
            raise ValueError("a record past its payload")
    return values


class _Pages:
    """The pages of a database file and of its WAL (later WAL frames replace earlier pages)."""

    def __init__(self, path: Path):
        data = Path(path).read_bytes()
        if len(data) < 100 or not data.startswith(b"SQLite format 3\x00"):
            raise ValueError("not an SQLite database")
        size = int.from_bytes(data[16:18], "big")
        self.size = 65536 if size == 1 else size
        if self.size < 512 or self.size & (self.size - 1):
            raise ValueError("a bad page size")
        self.usable = self.size - data[20]
        self.pages = {n + 1: data[n * self.size:(n + 1) * self.size]
                      for n in range(len(data) // self.size)}
        wal = Path(str(path) + "-wal")
        try:
            log = wal.read_bytes()
        except OSError:
            log = b""
        if len(log) >= 32 and int.from_bytes(log[8:12], "big") == self.size:
            at = 32
            while at + 24 + self.size <= len(log):
                number = int.from_bytes(log[at:at + 4], "big")
                if number:
                    self.pages[number] = log[at + 24:at + 24 + self.size]
                at += 24 + self.size

    def payload(self, page: bytes, i: int, size: int) -> bytes:
        """A cell's payload of `size` bytes from offset i, following its overflow chain."""
        u = self.usable
        x = u - 35
        if size <= x:
            return page[i:i + size]
        m = ((u - 12) * 32 // 255) - 23
        k = m + (size - m) % (u - 4)
        local = k if k <= x else m
        out = [page[i:i + local]]
        left = size - local
        nxt = int.from_bytes(page[i + local:i + local + 4], "big")
        seen = set()
        while left > 0:
            if nxt in seen or nxt not in self.pages:
                raise ValueError("a broken overflow chain")
            seen.add(nxt)
            over = self.pages[nxt]
            take = min(left, u - 4)
            out.append(over[4:4 + take])
            left -= take
            nxt = int.from_bytes(over[:4], "big")
        return b"".join(out)

    def rows(self):
        """(rowid, values) of every readable table-leaf cell, in page order."""
        for number in sorted(self.pages):
            page = self.pages[number]
            base = 100 if number == 1 else 0
            if len(page) < base + 8 or page[base] != 0x0D:
                continue
            cells = int.from_bytes(page[base + 3:base + 5], "big")
            for c in range(cells):
                try:
                    at = int.from_bytes(page[base + 8 + 2 * c:base + 10 + 2 * c], "big")
                    if not base + 8 <= at < len(page):
                        continue
                    size, i = _varint(page, at)
                    rowid, i = _varint(page, i)
                    if size > 1 << 30:
                        continue
                    yield rowid, _record(self.payload(page, i, size))
                except (ValueError, UnicodeDecodeError, struct.error):
                    continue


def readable_rows(path: Path) -> list[tuple[int, list]]:
    """Every table row that can still be read from a (damaged) SQLite file and its WAL."""
    return list(_Pages(path).rows())
