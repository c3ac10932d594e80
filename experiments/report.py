"""docs/RESULTS.md, generated whole, and the helpers the experiment scripts share.

    python experiments/report.py --results-md docs/RESULTS.md

writes every line of docs/RESULTS.md from the committed results JSON (experiments/results_doc.py),
and with it the aggregate over tasks, docs/results/aggregate.json and aggregate.png
(experiments/aggregate.py).
The helpers: `write_section` puts a script's markdown between `<!-- section: NAME -->` and
`<!-- /section: NAME -->` of a file of the user's choosing (the long per-script tables), so
rerunning a script rewrites its section and leaves the rest alone; `rerun_command`, `write_json`,
`pct` and `sr_ci` format and write what the scripts share.
"""
from __future__ import annotations

import json
import os
import re
import shlex
from collections.abc import Iterable, Sequence

RESULTS_MD = "docs/RESULTS.md"


def _markers(name: str) -> tuple[str, str]:
    if not re.fullmatch(r"[a-z0-9_]+", name):
        raise ValueError(f"section name {name!r}: use lower-case letters, digits and '_'")
    return f"<!-- section: {name} -->", f"<!-- /section: {name} -->"


def write_section(path: str, name: str, body: str) -> None:
    """Puts `body` (markdown) between the markers of section `name` in `path` (created if missing)."""
    start, end = _markers(name)
    text = open(path).read() if os.path.exists(path) else ""
    block = f"{start}\n{body.rstrip()}\n{end}"
    if start in text:
        if end not in text:
            raise ValueError(f"{path}: section {name!r} has its start marker but not {end!r}")
        before, rest = text.split(start, 1)
        _, after = rest.split(end, 1)
        text = before + block + after
    else:
        text = text.rstrip() + ("\n\n" if text.strip() else "") + block + "\n"
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def read_section(path: str, name: str) -> str | None:
    """The body of section `name` in `path`, or None."""
    start, end = _markers(name)
    if not os.path.exists(path):
        return None
    text = open(path).read()
    if start not in text or end not in text:
        return None
    return text.split(start, 1)[1].split(end, 1)[0].strip("\n")


def rerun_command(script: str, positionals: Sequence[str] = (),
                  options: Iterable[tuple[str, str | Sequence[str], str | Sequence[str]]] = ()) -> str:
    """The command that rewrites a section, for its "Made by" line: `python <script>`, the
    positionals, then each `(flag, value, default)` option whose value differs from its default
    (a list value repeats its flag; default None keeps the option always), each word quoted so
    that the line can be pasted into a shell."""
    words = ["python", script, *positionals]
    for flag, value, default in options:
        if value == default:
            continue
        for one in ([value] if isinstance(value, str) else value):
            words += [flag, one]
    return " ".join(_shell_word(word) for word in words)


def _shell_word(word: str) -> str:
    # double quotes read better than shlex's '...'"'"'...' for titles with an apostrophe; they are
    # safe while the word holds none of the characters the shell expands inside them
    if shlex.quote(word) == word or any(c in word for c in '"$`\\!'):
        return shlex.quote(word)
    return f'"{word}"'


def write_json(path: str, data) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(data, f, indent=1)


def pct(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{100 * x:.{digits}f}"


def sr_ci(row: dict) -> str:
    """'45.5 [38.8, 52.4]' (percent) for a result row with success_rate, ci_lo, ci_hi."""
    return f"{pct(row['success_rate'])} [{pct(row['ci_lo'])}, {pct(row['ci_hi'])}]"


def main(argv=None) -> int:
    """`python experiments/report.py --results-md docs/RESULTS.md`: the whole of docs/RESULTS.md
    (experiments/results_doc.py), which calls experiments/aggregate.py for its "Aggregate" section
    and rewrites docs/results/aggregate.json (aggregate.png too, unless --no-figures)."""
    import sys

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from experiments import results_doc

    return results_doc.main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
