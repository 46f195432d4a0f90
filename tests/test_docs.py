"""The user docs: README size, the README's results table against the shipped JSON, the words and
paths the docs may not use, and that every file the README points to exists. Fast: no episode runs.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from agents.loading import shipped_policy_names

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PRETRAINED = ROOT / "agents" / "pretrained"
CLASSICAL = ("mission_function", "length_rate", "rate_tracking")
#: The results table's recommended models (one per env).
RECOMMENDED = ("selector_TetherDeploy-v0", "ppo_es_TetherRetrieve-v0")
SETS = ("paper", "randomized", "missions", "fresh")
BEGIN, END = "<!-- results: begin -->", "<!-- results: end -->"


def doc_files() -> list[Path]:
    """Every Markdown file of the project's own text (README, changelog, docs, model cards), and the
    hyperparameter files, whose comments document the configs."""
    files = [README, ROOT / "CHANGELOG.md", PRETRAINED / "README.md"]
    files += sorted((ROOT / "docs").rglob("*.md"))
    files += sorted(PRETRAINED.glob("*/README.md"))
    files += sorted((ROOT / "tether_env" / "hyperparams").glob("*.yml"))  # the configs' comments are docs too
    return files


# ---------------------------------------------------------------------------------------------
# 1. Size
# ---------------------------------------------------------------------------------------------
def test_readme_is_short():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n < 300, f"README.md has {n} lines; move detail to docs/"


# ---------------------------------------------------------------------------------------------
# 2. The results-at-a-glance table
# ---------------------------------------------------------------------------------------------
NUMBER = re.compile(r"[-+\u2212]?\d+(?:\.\d+)?")


def numbers(cell: str) -> list[str]:
    """The numbers of a table cell as printed, signs normalised ('\u2212' and '+')."""
    return [t.replace("\u2212", "-").lstrip("+") for t in NUMBER.findall(cell)]


def table_rows(text: str) -> list[list[str]]:
    """The data rows (cells) of the table between the results markers."""
    if BEGIN not in text or END not in text:
        raise AssertionError(f"README.md needs the markers {BEGIN} and {END} around the results table")
    block = text.split(BEGIN, 1)[1].split(END, 1)[0]
    rows = [ln.strip() for ln in block.splitlines() if ln.strip().startswith("|")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    return [c for c in cells[2:]]  # header and separator first


def learned_name(comp: dict) -> str:
    names = [p for p in comp["sets"]["paper"]["policies"] if p not in CLASSICAL]
    assert len(names) == 1, names
    return names[0]


def heldout_record(model: str) -> dict:
    """The paired held-out run recorded in the model card: the output block of
    ``benchmarks/heldout_missions.py`` (header line, the law's line, the model's line)."""
    card = (PRETRAINED / model / "README.md").read_text(encoding="utf-8")
    head = re.search(r"^(\d+) missions of (\S+), reset seeds (\d+)\.\.(\d+)$", card, re.M)
    law = re.search(r"^law \(rate_tracking\)\s+success ([\d.]+), success-weighted\s+([\d.]+) min$", card, re.M)
    me = re.search(rf"^agents/pretrained/{re.escape(model)}\s+success ([\d.]+), success-weighted\s+([\d.]+) min; "
                   r"against the law ([-+][\d.]+) \+- ([\d.]+) min per mission", card, re.M)
    assert head and law and me, f"{model}/README.md has no recorded heldout_missions.py output"
    return {"missions": head.group(1), "seed": head.group(3), "law": [law.group(1), law.group(2)],
            "policy": [me.group(1), me.group(2)], "paired": [me.group(3).lstrip("+"), me.group(4)]}


def expected_cells(model: str, set_name: str) -> list[list[str]]:
    """The numbers the row (model, set) must print in its six data cells: the mission-function
    baseline, the tuned law, the shipped learned policy, the learned policy over seeds (mean and
    95 % CI of success and time), the paired difference on fresh missions, and the law's and the
    learned policy's mean gap to the time-optimal bound (%) with the episodes bounded of the set,
    then the learned policy's gap over its seeds (their number, the mean and 95 % CI, %)."""
    if set_name == "fresh":
        h = heldout_record(model)
        return [[], h["law"], h["policy"], [], h["paired"], []]
    comp = json.loads((PRETRAINED / model / "comparison.json").read_text(encoding="utf-8"))
    summ = json.loads((PRETRAINED / model / "summary.json").read_text(encoding="utf-8"))["metrics"]
    pols = comp["sets"][set_name]["policies"]

    def run(p: str) -> list[str]:
        r = pols[p]
        return [str(r["n_successes"]), str(r["n_episodes"]), f"{r['success_weighted_mission_time_min']:.1f}"]

    s = summ[f"{set_name}_success_rate"]
    t = summ[f"{set_name}_success_weighted_mission_time_min"]
    seeds = [f"{s['mean']:.3f}", f"{s['ci_low']:.3f}", f"{s['ci_high']:.3f}",
             f"{t['mean']:.1f}", f"{t['ci_low']:.1f}", f"{t['ci_high']:.1f}"]
    bound = comp["sets"][set_name].get("time_optimal")
    g = summ.get(f"{set_name}_optimality_gap")
    gaps = [] if bound is None else [
        *(f"{100 * pols[p]['optimality_gap']['mean']:.1f}" for p in ("rate_tracking", learned_name(comp))),
        str(bound["n_bounded"]), str(comp["sets"][set_name]["n_episodes"]), str(g["n"]),
        *(f"{100 * g[k]:.1f}" for k in ("mean", "ci_low", "ci_high"))]
    return [run("mission_function"), run("rate_tracking"), run(learned_name(comp)), seeds, [], gaps]


def row_key(cells: list[str]) -> tuple[str, str]:
    m = re.search(r"agents/pretrained/([\w.\-]+)", cells[0])
    assert m, f"results row names no model dir (agents/pretrained/<name>): {cells[0]!r}"
    words = cells[1].lower()
    kind = next((k for k in ("fresh", "paper", "randomized", "missions") if k in words), None)
    assert kind, f"results row names no set ({', '.join(SETS)}): {cells[1]!r}"
    return m.group(1), kind


def check_results(text: str) -> list[str]:
    """Every mismatch between the README's results table and the shipped files (empty: all agree)."""
    errors, seen = [], []
    for cells in table_rows(text):
        if len(cells) != 8:
            errors.append(f"results row has {len(cells)} cells, not 8: {cells}")
            continue
        model, kind = row_key(cells)
        seen.append((model, kind))
        if kind == "fresh":
            h = heldout_record(model)
            if numbers(cells[1]) != [h["missions"], h["seed"]]:
                errors.append(f"{model} fresh: the set cell {cells[1]!r} should name {h['missions']} missions, seeds {h['seed']}..")
        for i, want in enumerate(expected_cells(model, kind)):
            got = numbers(cells[2 + i])
            if got != want:
                errors.append(f"{model} {kind}, column {3 + i}: {cells[2 + i]!r} prints {got}, the shipped files give {want}")
    want_rows = [(m, k) for m in RECOMMENDED for k in SETS]
    if sorted(seen) != sorted(want_rows):
        errors.append(f"results rows {seen} should be one per recommended model and set: {want_rows}")
    return errors


def test_readme_results_match_the_shipped_json():
    errors = check_results(README.read_text(encoding="utf-8"))
    assert not errors, "\n".join(errors)


def test_results_check_catches_any_edited_number():
    text = README.read_text(encoding="utf-8")
    head, rest = text.split(BEGIN, 1)
    block, tail = rest.split(END, 1)
    lines = block.split("\n")
    data = [i for i, ln in enumerate(lines) if ln.strip().startswith("|")][2:]
    n_edits = 0
    for i in data:
        cells = lines[i].split("|")
        for j in range(3, len(cells) - 1):  # the data cells (after the leading '', model, set)
            for m in NUMBER.finditer(cells[j]):
                tok = m.group(0)
                new = tok[:-1] + str((int(tok[-1]) + 1) % 10)  # one printed digit changed
                edited = cells[:j] + [cells[j][:m.start()] + new + cells[j][m.end():]] + cells[j + 1:]
                mutated = lines[:i] + ["|".join(edited)] + lines[i + 1:]
                assert check_results(head + BEGIN + "\n".join(mutated) + END + tail), \
                    f"editing {tok!r} -> {new!r} in row {lines[i]!r} went unnoticed"
                n_edits += 1
    assert n_edits > 40


# ---------------------------------------------------------------------------------------------
# 3. Words and paths the project's text does not use
# ---------------------------------------------------------------------------------------------
FORBIDDEN = [
    (re.compile(r"the issue", re.I), "'the issue'"),
    (re.compile(r"issue's", re.I), "\"issue's\""),
    (re.compile(r"\bissues? \d", re.I), "an issue number"),
    (re.compile(r"this session", re.I), "'this session'"),
    (re.compile(r"this (2-core )?machine", re.I), "'this machine'"),
    (re.compile(r"(?<![\w.])runs/[\w.\-<>{}]+"), "a runs/<name> path (say 'a run dir' or --out DIR)"),
    (re.compile(r"/work/"), "a machine path"),
]


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_docs_use_no_session_words_or_machine_paths(path):
    assert path.exists(), f"{path.relative_to(ROOT)} is missing"
    text = path.read_text(encoding="utf-8")
    bad = [f"{what}: line {text[:m.start()].count(chr(10)) + 1}: {m.group(0)!r}"
           for rx, what in FORBIDDEN for m in rx.finditer(text)]
    assert not bad, "\n".join(bad)


NMPC_RUNS = sorted(p.parent.name for p in PRETRAINED.glob("*/nmpc.json"))  # the NMPC reference's run dirs


@pytest.mark.parametrize("model", shipped_policy_names() + NMPC_RUNS)
def test_shipped_model_has_a_card_and_a_portable_command(model):
    card = PRETRAINED / model / "README.md"
    assert card.exists(), f"agents/pretrained/{model} has no model card (README.md)"
    assert f"python train.py --evaluate agents/pretrained/{model}" in card.read_text(encoding="utf-8")
    cmd = (PRETRAINED / model / "command.txt").read_text(encoding="utf-8")
    assert "/work/" not in cmd and not re.search(r"(^|\s)/\S*python", cmd, re.M), cmd
    commands = [ln for ln in cmd.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert commands and all(re.match(r"python (train\.py|-m agents\.|benchmarks/)", ln) for ln in commands), commands


# ---------------------------------------------------------------------------------------------
# 4. Every file the README (and the docs) point to exists
# ---------------------------------------------------------------------------------------------
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
INLINE_CODE = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"^```.*?$(.*?)^```", re.M | re.S)
TOP = ("agents", "tether_env", "docs", "benchmarks", "tests", ".ci")
CODE_PATH = re.compile(r"(?<![\w/.\-])((?:%s)/[\w.\-/]*)" % "|".join(re.escape(t) for t in TOP))
PATHLIKE = re.compile(r"^\.?[\w\-]+(?:/[\w.\-]+)+/?$")


def referenced_paths(path: Path) -> list[tuple[str, Path]]:
    """(as written, resolved) for the Markdown links (relative to the file) and, repo-relative,
    the backticked paths and the repo paths inside code blocks."""
    text = path.read_text(encoding="utf-8")
    out = []
    for m in LINK.finditer(text):
        target = m.group(1).split("#", 1)[0]
        if not target or re.match(r"^[a-z][a-z0-9+.\-]*:", target):
            continue
        out.append((target, (path.parent / target)))
    prose = FENCE.sub("", text)
    for m in INLINE_CODE.finditer(prose):
        tok = m.group(1).strip()
        if PATHLIKE.match(tok) and not re.match(r"^[A-Z][A-Z0-9_]*/", tok):  # DIR/...: a placeholder
            out.append((tok, ROOT / tok))
    for block in FENCE.findall(text):
        for m in CODE_PATH.finditer(block):
            out.append((m.group(1), ROOT / m.group(1)))
    return out


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_linked_files_exist(path):
    missing = [written for written, p in referenced_paths(path) if not p.exists()]
    assert not missing, f"{path.relative_to(ROOT)} points to missing files: {missing}"


def test_readme_points_to_the_docs():
    refs = {p.resolve() for _, p in referenced_paths(README)}
    for doc in ("envs", "policies", "training", "evaluation", "results", "findings"):
        assert (ROOT / "docs" / f"{doc}.md").resolve() in refs, f"README.md does not link docs/{doc}.md"
    assert (ROOT / "agents" / "pretrained" / "README.md").resolve() in refs
