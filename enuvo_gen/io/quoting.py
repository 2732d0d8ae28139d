"""Quote user strings (file names) for the files enuvo-gen generates: shell words, TOML strings, shown names.

A user's file name reaches generated build files only inside a command line shown in a comment (Makefile,
CMake, a C block comment, a TOML comment) or a TOML string. :func:`shell_word` makes it one line of safe
characters: it can neither end the comment (no newline, no ``*/``, no trailing backslash that would continue
a Makefile comment), nor start a directive, nor expand in a shell (``$'...'`` quoting, runnable as shown).
:func:`toml_string` is a TOML basic string that ``tomllib`` reads back to the same text.
"""

import os

__all__ = ["shell_word", "shown_name", "toml_string"]

#: Characters a shell word may hold unquoted (and that are harmless in every comment syntax we write).
_PLAIN = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-+./=:,@%")


def shell_word(text: str) -> str:
    """``text`` as one POSIX-shell word on one line of ASCII: as is when plain, else bash ``$'...'`` with
    every other character escaped (``\\xHH``, ``\\uHHHH``, ``\\UHHHHHHHH``), so ``*/``, ``#``, ``$``,
    quotes, backslashes and control characters never appear raw."""
    if text and all(ch in _PLAIN for ch in text):
        return text
    out = []
    for ch in text:
        code = ord(ch)
        if ch in _PLAIN:
            out.append(ch)
        elif code < 0x80:
            out.append(f"\\x{code:02x}")
        elif 0xD800 <= code <= 0xDFFF:          # an undecodable byte of the name (surrogateescape)
            out.append(f"\\x{code - 0xDC00:02x}" if 0xDC80 <= code <= 0xDCFF else "\\ufffd")
        elif code <= 0xFFFF:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    return "$'" + "".join(out) + "'"


def shown_name(text: str) -> str:
    """``text`` (a file name) with each byte that was not UTF-8 shown as ``\\xHH``: Python decodes such a byte
    of a name to a lone surrogate (surrogateescape), which no UTF-8 file, plot text or stream can hold. As
    ``os.fsencode(text).decode("utf-8", "backslashreplace")``; a name of valid UTF-8 is returned as it is."""
    if text.isascii():
        return text
    try:
        blob = os.fsencode(text)
    except UnicodeEncodeError:   # a lone surrogate that no byte made (U+D800): say what cannot be shown
        return text.encode("utf-8", "backslashreplace").decode("ascii")
    return blob.decode("utf-8", "backslashreplace")


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string: quotes, backslashes and control characters escaped; a character that
    cannot be encoded (a lone surrogate from an undecodable file name) becomes U+FFFD."""
    out = ['"']
    for ch in text:
        code = ord(ch)
        if ch in ('"', "\\"):
            out.append("\\" + ch)
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04X}")
        elif 0xD800 <= code <= 0xDFFF:
            out.append("\\uFFFD")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)
