"""The documentation: no words about how the work was organised, every cited path exists, a short README.

(a) Every tracked (or new, not ignored) text file is searched for prose about how the work was
    organised: numbered sessions, issue / tracker numbers, "what changed", commits told as a story.
    Code words such as a ``--rounds`` option, ``round()`` calls or the "rounds" of a benchmark are
    not flagged.
(b) Every relative path (and heading anchor) that README.md, docs/**/*.md, CONTRIBUTING.md and
    pretrained/PROVENANCE.md cite (markdown links, backticked paths and paths in code blocks that
    start at a folder of the repository) exists.
(c) README.md has at most 260 lines.
"""

from __future__ import annotations

import glob
import itertools
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SELF = Path(__file__).resolve()

TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".toml", ".txt", ".cfg", ".ipynb"}
TEXT_NAMES = {"Makefile", "run"}  # Makefile, .ci/run
SKIP_PREFIXES = ("tests/data/",)

# Prose about how the work was organised (case-insensitive). Each pattern names a phrase, never a
# bare word that code uses: "round" / "rounds" / "--rounds", "session" (a SUMO session) stay legal.
ORGANISATION_PATTERNS = {
    "numbered session": r"\bsessions?[ -]\d+",
    "session as a time": r"\b(?:this|that|previous|next|earlier|later|same|last|one) session\b|\bsession's\b",
    "tried in a session": r"\btried in (?:a |the )?session\b|\bsince session\b",
    "issue number": r"\bissues? #?\d+",
    "issue as a goal": r"\b(?:the|this|that) (?:\w+ )?issue's\b|\bof the issue\b|\bthe issue's\b",
    "tracker": r"\b(?:the|an?|our|issue|bug) tracker\b|\btracker (?:number|item|entry|id)\b",
    "issue reference": r"(?:^|[\s(\[,;])#\d{2,4}\b(?![0-9a-fA-F])",
    "round of work": r"\brounds? \d+ of work\b|\brounds? of work\b",
    "what changed": r"\bwhat (?:\w+ )?changed\b",
    "we then": r"\bwe then\b",
    "commit as narrative": (
        r"\b(?:previous|next|last|this) commit\b|\breverted in\b"
        r"|\b(?:commit|checkout of|worktree of)\s+`?[0-9a-f]{7,40}\b"
    ),
}
ORGANISATION_RE = {name: re.compile(p, re.IGNORECASE) for name, p in ORGANISATION_PATTERNS.items()}


def _repo_files() -> list[str]:
    """Tracked files and new ones that git does not ignore (what the next commit may hold)."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("git is not available")
    return sorted({line for line in out.splitlines() if line})


def _is_text(rel: str) -> bool:
    path = Path(rel)
    if rel.startswith(SKIP_PREFIXES):
        return False
    if path.suffix not in TEXT_SUFFIXES and path.name not in TEXT_NAMES:
        return False
    if path.name == "run" and rel != ".ci/run":
        return False
    return (ROOT / rel).is_file()


def _text_files() -> list[Path]:
    files = []
    for rel in _repo_files():
        if not _is_text(rel):
            continue
        path = ROOT / rel
        if path.resolve() == SELF:
            continue
        try:
            data = path.read_bytes()
        except OSError:
            continue
        if b"\0" in data[:8192]:  # binary
            continue
        files.append(path)
    return files


def organisation_hits(paths: list[Path]) -> list[str]:
    hits = []
    for path in paths:
        text = path.read_text(encoding="utf-8", errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            for name, rx in ORGANISATION_RE.items():
                m = rx.search(line)
                if m:
                    rel = path.relative_to(ROOT)
                    hits.append(f"{rel}:{lineno}: [{name}] {line.strip()[:160]}")
                    break
    return hits


def test_patterns_catch_prose_not_code():
    flagged = [
        "seed 0 of session 5 at 0.97",
        "sessions 7 and 8",
        "the session-4 runs",
        "(issue 13)",
        "what issue 14 calls",
        "the throughput issue's targets",
        "the bar of the issue",
        "see the tracker",
        "on the issue tracker",
        "fixed in #123",
        "round 3 of work",
        "What this session changed",
        "what changed",
        "the previous commit (48435c7)",
        "commit 305d583, reverted in the next",
        "a checkout of 983356a",
        "tried in session",
        "we then ran it",
    ]
    legal = [
        "--rounds 3",
        "round(x, 2)",
        "Three rounds of the default regime",
        "rounds = 5",
        "SumoSession()",
        "the SUMO session is closed",
        "sumo_session.py",
        "color='#333'",
        "'#1f77b4'",
        "issue a warning",
        "x[#]",
        "changes the rate",
        "what it changes",
        "git revision `00599bb`",
        "one small tracker",
        "the resource tracker",
    ]

    def hit(s):
        return any(rx.search(s) for rx in ORGANISATION_RE.values())

    assert [s for s in flagged if not hit(s)] == []
    assert [s for s in legal if hit(s)] == []


def test_no_words_about_how_the_work_was_organised():
    hits = organisation_hits(_text_files())
    assert not hits, f"{len(hits)} lines about how the work was organised:\n" + "\n".join(hits)


# --- (b) cited paths exist ------------------------------------------------------------------------

LINK_RE = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
BACKTICK_RE = re.compile(r"`([^`\n]+)`")
FENCE_RE = re.compile(r"^```.*?$(.*?)^```", re.MULTILINE | re.DOTALL)
PATH_CHARS = re.compile(r"^[\w.\-/{},*]+$")


def _top_level() -> set[str]:
    names = {rel.split("/", 1)[0] for rel in _repo_files() if "/" in rel}
    return names | {"benchmarks", "experiments", "merge_rl", "conf", "docs", "tests", "pretrained", "notebooks"}


def _expand(path: str) -> list[str]:
    """Shell-like brace expansion: a{b,c}d -> abd, acd."""
    m = re.search(r"\{([^{}]*)\}", path)
    if not m:
        return [path]
    head, tail = path[: m.start()], path[m.end() :]
    return list(itertools.chain.from_iterable(_expand(head + alt + tail) for alt in m.group(1).split(",")))


def _exists(path: str, base: Path) -> bool:
    for p in _expand(path):
        target = base / p.rstrip("/")
        if "*" in p:
            if not glob.glob(str(target)):
                return False
        elif not target.exists():
            return False
    return True


def _looks_like_repo_path(token: str, top: set[str]) -> bool:
    token = token.strip().strip("[]").rstrip(".,;:)")
    if not PATH_CHARS.match(token) or "/" not in token or token.startswith(("/", "~")):
        return False
    first = token.split("/", 1)[0]
    return first in top


def _cited_paths(md: Path) -> list[tuple[str, Path]]:
    """(path, base it is relative to) for every relative path that md cites."""
    text = md.read_text(encoding="utf-8")
    top = _top_level()
    cited = []
    for target in LINK_RE.findall(text):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        target = target.split("#", 1)[0]
        if target:
            cited.append((target, md.parent))
    fences = FENCE_RE.findall(text)
    prose = FENCE_RE.sub("", text)
    tokens = [t for span in BACKTICK_RE.findall(prose) for t in re.split(r"[\s=]+", span)]
    tokens += [t for block in fences for t in re.split(r"[\s=\"']+", block)]
    for token in tokens:
        token = token.strip().strip("[]").rstrip(".,;:)")
        if _looks_like_repo_path(token, top):
            cited.append((token, ROOT))
    return cited


def _docs() -> list[Path]:
    extra = [ROOT / name for name in ("CONTRIBUTING.md", "pretrained/PROVENANCE.md") if (ROOT / name).exists()]
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), *extra]


def test_brace_expansion_and_path_detection():
    assert _expand("a/b{0.3,1.0}/c{,_x}.md") == ["a/b0.3/c.md", "a/b0.3/c_x.md", "a/b1.0/c.md", "a/b1.0/c_x.md"]
    top = {"benchmarks", "merge_rl"}
    assert _looks_like_repo_path("benchmarks/results/x.json", top)
    assert _looks_like_repo_path("merge_rl/envs", top)
    assert not _looks_like_repo_path("runs/demo", top)
    assert not _looks_like_repo_path("scalars/<metric>.csv", top)
    assert not _looks_like_repo_path("python", top)


def test_every_cited_path_exists():
    missing = []
    for md in _docs():
        for path, base in _cited_paths(md):
            if not _exists(path, base):
                missing.append(f"{md.relative_to(ROOT)}: {path}")
    assert not missing, "cited paths that do not exist:\n" + "\n".join(sorted(set(missing)))


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    text = FENCE_RE.sub("", md.read_text(encoding="utf-8"))
    return {_slug(m) for m in re.findall(r"^#{1,6}\s+(.+?)\s*$", text, re.MULTILINE)}


def test_every_cited_anchor_exists():
    missing = []
    for md in _docs():
        for target in LINK_RE.findall(md.read_text(encoding="utf-8")):
            if re.match(r"^[a-z]+:", target) or "#" not in target:
                continue
            path, anchor = target.split("#", 1)
            doc = (md.parent / path) if path else md
            if doc.suffix == ".md" and doc.exists() and anchor not in _anchors(doc):
                missing.append(f"{md.relative_to(ROOT)}: {target}")
    assert not missing, "links to headings that do not exist:\n" + "\n".join(missing)


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 260, f"README.md has {len(lines)} lines (at most 260)"
