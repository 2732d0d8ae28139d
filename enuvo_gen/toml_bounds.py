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


def toml_bounds_problem(text: str) -> str | None:
    """The first bound (module doc) ``text`` passes, as 'line N: ...', or None. Linear in the text's length."""
    keys = 0
    stack: list[str] = []        # the arrays ('[') and inline tables ('{') open in the current value
    expect_key = True            # at a line's start outside any value, after '{' or after ',' in an inline table
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c in " \t\r":
            i += 1
        elif c == "#":
            i = _line_end(text, i)
        elif c == "\n":
            expect_key = expect_key or not stack
            i += 1
        elif expect_key and c not in "]},":     # an empty inline table, a trailing comma: no key
            start, header = i, not stack and c == "["
            if header:
                i += 2 if text.startswith("[[", i) else 1
            parts = 1
            while i < n:
                m = _KEY_STOP.search(text, i)
                end = m.start() if m else n
                parts += text.count(".", i, end)
                if parts > MAX_KEY_PARTS:
                    return (f"line {_line(text, start)}: a key of more than {MAX_KEY_PARTS} dotted parts "
                            f"({text[start:start + 40].strip()}...); keys have at most {MAX_KEY_PARTS}")
                i = end
                if i < n and text[i] in "\"'":
                    i = _string_end(text, i)
                    continue
                break
            keys += 1
            if keys > MAX_KEYS:
                return f"line {_line(text, start)}: more than {MAX_KEYS} keys; a parameter file holds a few hundred"
            expect_key = False
            if i < n and text[i] != "\n":
                i += 1                                   # past '=' (or a header's ']')
        elif c in "\"'":
            i = _string_end(text, i)
        elif c in "[{":
            stack.append(c)
            if len(stack) > MAX_DEPTH:
                return f"line {_line(text, i)}: arrays or tables nested too deeply (more than {MAX_DEPTH})"
            expect_key = c == "{"
            i += 1
        elif c in "]}":
            if stack:
                stack.pop()
            expect_key = False
            i += 1
        elif c == ",":
            expect_key = bool(stack) and stack[-1] == "{"
            i += 1
        else:
            m = (_ARRAY_STOP if stack and stack[-1] == "[" else _VALUE_STOP).search(text, i)
            i = m.start() if m else n
    return None
