"""How String values travel in the coupling vector: each distinct text stands there as its code in a table.

The coupling vector is float64, so a String connection's scalars hold integer codes (exact in a double), and
:class:`StringTable` maps each code to the text's bytes as the FMU gave them (FMI 2.0 strings are UTF-8; they
are held as they are, never decoded on the way). Equal texts get the same code, so the master compares two
String values by comparing their codes, and nothing else of the loop needs to know a String from an Integer:
a String is a *discrete* coupling value, held constant over the step, never interpolated, extrapolated or
accelerated (master/schemes.py).

Codes of texts that no coupling state refers to any more are dropped after an accepted step
(:meth:`StringTable.keep`), so a String output that changes every step does not make the table grow with the
run. A checkpoint keeps the texts of the codes it holds (:meth:`StringTable.texts`).

>>> table = StringTable()
>>> table.code(b"idle"), table.code(b"cooling"), table.code(b"idle")
(0, 1, 0)
>>> table.text(1)
b'cooling'
>>> table.keep({1}); len(table)
1
"""

from __future__ import annotations

#: entries the table may hold beyond those in use before it drops the unused ones (the drop is O(table size),
#: so doing it once per this many new texts keeps its cost per step O(1))
SLACK = 256


class StringTable:
    """Integer codes for String values (bytes), shared by every String port of one coupling graph."""

    def __init__(self):
        self._codes: dict[bytes, int] = {}
        self._texts: dict[int, bytes] = {}
        self._next = 0

    def __len__(self) -> int:
        return len(self._texts)

    def code(self, text: bytes | None) -> int:
        """The code of ``text`` (a NULL string reads as b"", as libcosim reads it)."""
        text = text or b""
        code = self._codes.get(text)
        if code is None:
            code = self._codes[text] = self._next
            self._texts[code] = text
            self._next += 1
        return code

    def text(self, code: float) -> bytes:
        """The text of a code the table gave out (a float from the coupling vector)."""
        return self._texts[int(code)]

    def keep(self, codes) -> None:
        """Drop every entry whose code is not in ``codes`` (those the coupling states still hold)."""
        keep = {int(c) for c in codes}
        self._texts = {c: t for c, t in self._texts.items() if c in keep}
        self._codes = {t: c for c, t in self._texts.items()}

    def texts(self, codes) -> dict[int, bytes]:
        """``{code: text}`` of these codes (what a checkpoint stores beside its coupling vectors)."""
        return {int(c): self._texts[int(c)] for c in codes}

    def restore(self, texts: dict[int, bytes]) -> None:
        """Hold exactly these entries (from :meth:`texts`); new texts get codes above them."""
        self._texts = {int(c): bytes(t) for c, t in texts.items()}
        self._codes = {t: c for c, t in self._texts.items()}
        self._next = max(self._texts, default=-1) + 1
