"""The values and sizes of named symbols in the symbol tables of an ELF shared object (64-bit, little-endian).

:func:`winding_env.servo.attach` needs the address of a table PyBullet's shared object keeps but does not export
(its client handles); the object's own symbol table (``.symtab``, kept in PyPI's pybullet wheels) gives its value
relative to an exported function's, and the loader gives that function's address. A stripped object has no
``.symtab``: the names are then not found, and the caller falls back.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path

_SHT_SYMTAB, _SHT_DYNSYM = 2, 11
_SECTION = struct.Struct("<IIQQQQIIQQ")  # Elf64_Shdr: name, type, flags, addr, offset, size, link, info, align, entsize
_SYMBOL = struct.Struct("<IBBHQQ")  # Elf64_Sym: name, info, other, shndx, value, size


class ElfError(ValueError):
    """The file is not a 64-bit little-endian ELF object, or its section table is malformed."""


def symbol_values(path: str | Path, names: Iterable[str]) -> dict[str, tuple[int, int]]:
    """``{name: (value, size)}`` of each of ``names`` defined in the file's symbol tables; missing names are left out.

    The static table (``.symtab``) is read before the dynamic one; the first definition of a name counts.

    Raises:
        ElfError: If ``path`` is not a 64-bit little-endian ELF file or its tables run past its end.
        OSError: If it cannot be read.
    """
    wanted, found = set(names), {}
    with open(path, "rb") as f:
        header = f.read(64)
        if len(header) < 64 or header[:4] != b"\x7fELF" or header[4] != 2 or header[5] != 1:
            raise ElfError(f"{path} is not a 64-bit little-endian ELF file")
        (section_offset,) = struct.unpack_from("<Q", header, 0x28)
        entry_size, count = struct.unpack_from("<HH", header, 0x3A)
        if entry_size != _SECTION.size:
            raise ElfError(f"{path}: unexpected section header size {entry_size}")
        f.seek(section_offset)
        raw = f.read(entry_size * count)
        if len(raw) != entry_size * count:
            raise ElfError(f"{path}: the section table runs past the end of the file")
        sections = [_SECTION.unpack_from(raw, i * entry_size) for i in range(count)]
        tables = [s for s in sections if s[1] == _SHT_SYMTAB] + [s for s in sections if s[1] == _SHT_DYNSYM]
        for table in tables:
            if table[6] >= count:
                raise ElfError(f"{path}: a symbol table names a string table that does not exist")
            strings_section = sections[table[6]]
            f.seek(strings_section[4])
            strings = f.read(strings_section[5])
            f.seek(table[4])
            symbols = f.read(table[5])
            for offset in range(0, len(symbols) - _SYMBOL.size + 1, _SYMBOL.size):
                name_at, _, _, section, value, size = _SYMBOL.unpack_from(symbols, offset)
                if section == 0 or name_at >= len(strings):  # undefined here
                    continue
                end = strings.find(b"\0", name_at)
                name = strings[name_at : end if end >= 0 else len(strings)].decode("utf-8", "replace")
                if name in wanted and name not in found:
                    found[name] = (value, size)
    return found
