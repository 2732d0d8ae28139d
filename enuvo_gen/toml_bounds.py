"""Bounds on TOML text before ``tomllib`` parses it: keys, parts of one key, nesting (one linear pass).

``tomllib`` takes time quadratic in the parts of a dotted key (``a.a.a... = 1``: 10 000 parts in 20 kB take
4.5 s, 40 000 parts 55 s, on this machine), so a parameter file under the size limit could still hold a command
for minutes. :func:`toml_bounds_problem` reads the text once, lexically (strings and comments skipped, keys
told from values by where they stand), and says which bound the text passes first: more than
:data:`MAX_KEYS` keys, a key of more than :data:`MAX_KEY_PARTS` parts, or arrays and inline tables nested more
than :data:`MAX_DEPTH` deep. It is exact on valid TOML; on invalid TOML it may count differently, and ``tomllib``
then refuses the text anyway. A parameter file holds a few hundred keys of at most 3 parts.
"""
import re

__all__ = ["MAX_KEYS", "MAX_KEY_PARTS", "MAX_DEPTH", "toml_bounds_problem"]

#: Most keys (every ``key = value``, inline tables' included, and every table header) a file may hold.
MAX_KEYS = 4096
#: Most dotted parts of one key or table header (``[controller.paper]`` has 2).
MAX_KEY_PARTS = 16
#: Deepest nesting of arrays and inline tables in a value.
MAX_DEPTH = 32

#: In a value: the next character that matters (a string, a bracket, a comma, a comment, a line end).
_VALUE_STOP = re.compile(r"[\"'\[\]{},#\n]")
#: The same in an array, where commas and line ends change nothing (a long array is one jump).
_ARRAY_STOP = re.compile(r"[\"'\[\]{}#]")
#: In a key: the next quote or the end of the key (``=`` for a key/value pair, ``]`` for a header, a line end).
_KEY_STOP = re.compile(r"[\"'=\]\n]")
_BASIC = re.compile(r'"(?:[^"\\\n]|\\.)*"')
_MULTI_BASIC = re.compile(r'"""(?:[^\\"]|\\.|"(?!""))*"""', re.DOTALL)


def _string_end(text: str, i: int) -> int:
    """The index after the string that starts at ``text[i]`` (a quote); an unterminated one ends its line."""
    if text.startswith('"""', i):
        m = _MULTI_BASIC.match(text, i)
        return _closing_run(text, m.end(), '"') if m else len(text)
    if text.startswith("'''", i):
        end = text.find("'''", i + 3)
        return len(text) if end < 0 else _closing_run(text, end + 3, "'")
    if text[i] == '"':
        m = _BASIC.match(text, i)
        if m:
            return m.end()
    else:
        end = text.find("'", i + 1, _line_end(text, i))
        if end >= 0:
            return end + 1
    return _line_end(text, i)


def _closing_run(text: str, end: int, quote: str) -> int:
    """A multi-line string may end in up to 2 quotes of its own before its closing 3 (``'''a'''''``)."""
    for _ in range(2):
        if text.startswith(quote, end):
            end += 1
    return end


def _line_end(text: str, i: int) -> int:
    end = text.find("\n", i)
    return len(text) if end < 0 else end


def _line(text: str, i: int) -> int:
    return text.count("\n", 0, i) + 1


class _Scan:
    """One linear pass over the text: the position ``i``, the ``keys`` counted so far, the arrays ('[') and inline
    tables ('{') open in the current value (``stack``) and whether a key is expected (at a line's start outside any
    value, after '{' or after ',' in an inline table). Each method reads one kind of token from ``i`` and returns
    the bound it passes first, or None."""

    def __init__(self, text: str) -> None:
        self.text, self.n, self.i = text, len(text), 0
        self.keys = 0
        self.stack: list[str] = []
        self.expect_key = True

    def token(self) -> str | None:
        """Read the token at ``i`` (whitespace, a comment, a line end, a key, a string, a bracket, a comma or a run
        of a value)."""
        c = self.text[self.i]
        if c in " \t\r":
            self.i += 1
        elif c == "#":
            self.i = _line_end(self.text, self.i)
        elif c == "\n":
            self.expect_key = self.expect_key or not self.stack
            self.i += 1
        elif self.expect_key and c not in "]},":     # an empty inline table, a trailing comma: no key
            return self.key()
        elif c in "\"'":
            self.i = _string_end(self.text, self.i)
        elif c in "[{":
            return self.open(c)
        elif c in "]}":
            self.close()
        elif c == ",":
            self.expect_key = bool(self.stack) and self.stack[-1] == "{"
            self.i += 1
        else:
            self.value_run()
        return None

    def key(self) -> str | None:
        """A key of a key/value pair or a table header (``[t]``, ``[[t]]``): its parts and the key count bounded;
        ``i`` ends past its '=' (or the header's ']')."""
        text, start = self.text, self.i
        if not self.stack and text[start] == "[":
            self.i += 2 if text.startswith("[[", start) else 1
        problem = self.key_parts(start)
        if problem:
            return problem
        self.keys += 1
        if self.keys > MAX_KEYS:
            return f"line {_line(text, start)}: more than {MAX_KEYS} keys; a parameter file holds a few hundred"
        self.expect_key = False
        if self.i < self.n and text[self.i] != "\n":
            self.i += 1                                   # past '=' (or a header's ']')
        return None

    def key_parts(self, start: int) -> str | None:
        """Move ``i`` to the end of the key that starts at ``start`` (quoted parts skipped whole), counting its
        dotted parts; the bound's message when they exceed :data:`MAX_KEY_PARTS`."""
        text, n = self.text, self.n
        parts = 1
        while self.i < n:
            m = _KEY_STOP.search(text, self.i)
            end = m.start() if m else n
            parts += text.count(".", self.i, end)
            if parts > MAX_KEY_PARTS:
                return (f"line {_line(text, start)}: a key of more than {MAX_KEY_PARTS} dotted parts "
                        f"({text[start:start + 40].strip()}...); keys have at most {MAX_KEY_PARTS}")
            self.i = end
            if self.i < n and text[self.i] in "\"'":
                self.i = _string_end(text, self.i)
                continue
            break
        return None

    def open(self, c: str) -> str | None:
        """An array or inline table opens: the nesting bounded by :data:`MAX_DEPTH`."""
        self.stack.append(c)
        if len(self.stack) > MAX_DEPTH:
            return f"line {_line(self.text, self.i)}: arrays or tables nested too deeply (more than {MAX_DEPTH})"
        self.expect_key = c == "{"
        self.i += 1
        return None

    def close(self) -> None:
        """An array or inline table closes (a stray closing bracket changes nothing)."""
        if self.stack:
            self.stack.pop()
        self.expect_key = False
        self.i += 1

    def value_run(self) -> None:
        """Skip a run of a value up to the next character that matters (in an array, commas and line ends do not)."""
        m = (_ARRAY_STOP if self.stack and self.stack[-1] == "[" else _VALUE_STOP).search(self.text, self.i)
        self.i = m.start() if m else self.n


def toml_bounds_problem(text: str) -> str | None:
    """The first bound (module doc) ``text`` passes, as 'line N: ...', or None. Linear in the text's length."""
    scan = _Scan(text)
    while scan.i < scan.n:
        problem = scan.token()
        if problem:
            return problem
    return None
