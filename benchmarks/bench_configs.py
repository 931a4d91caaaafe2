"""Is every bad config refused at once? Mutated search and world files given to ``companion sim``.

    python -m benchmarks.bench_configs [--workers 2] [--limit N]

From ``configs/search.yaml`` and ``configs/world.yaml``, every leaf value is replaced in turn
by a wrong type (a string, a list, a mapping), NaN, infinity, a huge value (1e300), its
negative and zero; every section is removed and an unknown key added to it; and the files
are cut short (broken YAML) and given an alias bomb. Each mutant goes to ``companion sim``
(``--search`` or ``--world``) with its own ``--out-dir``. A mutant is *refused* when the
command exits 2 within 5 s with exactly one short line on stderr, no traceback, and no run
folder. Anything else is listed: exit code, seconds, the first line said, and whether it
got as far as starting a flight (a mutant that is in fact valid, such as zero where zero is
allowed, is listed too, to be judged). Prints a JSON summary.
"""

import argparse
import concurrent.futures
import copy
import json
import math
import pathlib
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import yaml

REPO = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
DEADLINE_S = 5.0
SHORT_LINE = 200
BOMB = 'a: &a ["x","x","x","x","x","x","x","x","x"]\n' + "".join(
    f"{c}: &{c} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n"
    for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)


def _leaves(node: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list) and node and all(isinstance(x, (int, float)) for x in node):
        yield path
        for i in range(len(node)):
            yield (*path, i)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))
    else:
        yield path


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    out = copy.deepcopy(doc)
    node = out
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return out


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def mutants(name: str) -> Iterator[tuple[str, str]]:
    """(label, file text) for every mutant of one config file."""
    text = (CONFIGS / name).read_text()
    doc = yaml.safe_load(text)
    for path in _leaves(doc):
        where = ".".join(map(str, path))
        value = _get(doc, path)
        bad: list[tuple[str, Any]] = [("string", "oops"), ("list", [1, 2]), ("mapping", {"x": 1})]
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            bad += [("nan", math.nan), ("inf", math.inf), ("huge", 1e300)]
            bad += [("negative", -abs(value) - 1.0), ("zero", 0)]
        for label, v in bad:
            yield f"{name}:{where}={label}", yaml.safe_dump(_set(doc, path, v))
    for key, section in doc.items():
        rest = {k: v for k, v in doc.items() if k != key}
        yield f"{name}:{key}=missing", yaml.safe_dump(rest)
        if isinstance(section, dict):
            yield f"{name}:{key}.bogus=unknown", yaml.safe_dump(_set(doc, (key, "bogus"), 1))
    yield f"{name}:bogus=unknown", yaml.safe_dump({**doc, "bogus": 1})
    for cut in (0.3, 0.6, 0.9):
        yield f"{name}:cut{cut}", text[: int(len(text) * cut)] + "\n  - [unclosed\n"
    yield f"{name}:alias-bomb", BOMB + text


def _try(label: str, text: str, tmp: pathlib.Path) -> dict[str, Any]:
    name = label.split(":", 1)[0]
    case = tmp / f"{abs(hash(label))}"
    case.mkdir()
    path = case / name
    path.write_text(text)
    flag = "--search" if name.startswith("search") else "--world"
    out = case / "run"
    t0 = time.monotonic()
    try:
        res = subprocess.run(
            [sys.executable, "-m", "companion", "sim", flag, str(path), "--out-dir", str(out)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=DEADLINE_S * 3,
            check=False,
        )
        code, err = res.returncode, res.stderr
    except subprocess.TimeoutExpired as exc:
        code, err = None, (exc.stderr or b"").decode(errors="replace")
    seconds = time.monotonic() - t0
    lines = [ln.replace(str(path), name) for ln in err.splitlines() if ln.strip()]
    refused = (
        code == 2
        and seconds <= DEADLINE_S
        and len(lines) == 1
        and len(lines[0]) <= SHORT_LINE
        and "Traceback" not in err
        and not out.exists()
    )
    return {
        "mutant": label,
        "refused": refused,
        "exit": code,
        "seconds": round(seconds, 1),
        "said": lines[0][:160] if lines else "",
        "flew": (out / "flight.tlog").exists(),
    }


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_configs")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--limit", type=int, default=0, help="try only the first N mutants")
    args = p.parse_args()
    cases = [m for name in ("search.yaml", "world.yaml") for m in mutants(name)]
    if args.limit:
        cases = cases[: args.limit]
    with (
        tempfile.TemporaryDirectory() as tmp,
        concurrent.futures.ThreadPoolExecutor(args.workers) as pool,
    ):
        results = list(pool.map(lambda c: _try(c[0], c[1], pathlib.Path(tmp)), cases))
    not_refused = [r for r in results if not r["refused"]]
    print(
        json.dumps(
            {
                "mutants": len(results),
                "refused": len(results) - len(not_refused),
                "slowest_refusal_s": max(
                    (r["seconds"] for r in results if r["refused"]), default=0
                ),
                "not_refused": not_refused,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
