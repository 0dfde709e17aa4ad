"""The tracked files speak of the project only: no issue or task numbers, work sessions,
attempts, development worktrees, branches or people, no notes outside the repository, and
no absolute paths of one machine. Those belong in commit messages; the files say what
explorer does, how to use it and what was measured.

Every text file ``git ls-files`` lists is read, except binary files, images and this file
(it names the words it looks for). A pattern's match counts where it starts a word or a
path: inside an identifier or a longer path (``self.session``, ``start_new_session``,
``.tools/cbmc/root/``) it is code, not prose. A counted match fails the test unless an entry
of ``ALLOWED`` (a regex, with the technical sense it stands for) covers it.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()

PATTERNS: dict[str, tuple[str, ...]] = {
    "an issue, task or pull-request number": (
        r"issues?\s*#?\s*\d+", r"tasks?\s*#?\s*\d+", r"tickets?\s*#?\s*\d+",
        r"PRs?\s*#?\s*\d+", r"pull requests?\s*#?\s*\d+"),
    "the development issue": (r"the issues?\b",),
    "a work session": (r"sessions?\b",),
    "an attempt": (r"attempts?\b",),
    "a development worktree or branch": (
        r"worktrees?\b", r"wt\d+\w*", r"work-\d+\w*", r"integ(?:ration)? branch\b"),
    "who did the work": (
        r"the lead\b", r"lead(?:'s)? (?:runs?|ran|code|checkout|machine)\b",
        r"lead-(?:runs|code)\b", r"helpers? (?:ran|measured|wrote|found)\b"),
    "notes outside the repository": (
        r"\.\./shared\b", r"shared/(?:paper|notes)\b", r"abstractions-paper\.tex",
        r"DESIGN\.md\b", r"STYLE\.md\b", r"REFERENCE\.md\b"),
    "an absolute path of one machine": (r"/(?:work|root|home|mnt|tmp)/", r"/Users/"),
}
"""What the files must not say: {what it is: regexes}. A regex in lower case matches in any
case, one with capitals as written. Each starts with plain text, which keeps the scan fast
(an alternation or a case-insensitive flag at the start makes it several times slower)."""

CONTINUES = re.compile(r"[\w.~$}/-]")
"""A match right after one of these characters continues an identifier or a path."""

ALLOWED: list[tuple[str, str]] = [
    (r'scope="session"|pytest_session\w*\(session\b|\bsession\.exitstatus\b',
     "pytest's session: the fixture scope, the hook's argument"),
]
"""Technical senses of those words: (regex on the line, the sense it stands for)."""

SKIPPED_SUFFIXES = {".png", ".jpg", ".jpeg", ".gif", ".webp", ".ico", ".pdf", ".pt", ".onnx",
                    ".npz", ".npy", ".zip", ".gz"}
"""Binary files and images: nothing to read as text (a NUL byte marks the others)."""

_PATTERNS = [(kind, re.compile(regex), regex != regex.lower())
             for kind, regexes in PATTERNS.items() for regex in regexes]
_ALLOWED = [re.compile(regex) for regex, _ in ALLOWED]
_LOWER = str.maketrans("ABCDEFGHIJKLMNOPQRSTUVWXYZ", "abcdefghijklmnopqrstuvwxyz")


def _allowed(line: str, start: int, end: int) -> bool:
    """Whether an ``ALLOWED`` entry covers ``line[start:end]``."""
    return any(m.start() <= start and end <= m.end()
               for allowed in _ALLOWED for m in allowed.finditer(line))


def findings(path: str, text: str) -> list[str]:
    """``path:line: what ('the words'): the line`` for every match in ``text`` that counts,
    in the order of the text."""
    lower = text.translate(_LOWER)  # ASCII only: the offsets stay those of the text
    matches = sorted((match.start(), match.end(), kind)
                     for kind, pattern, as_written in _PATTERNS
                     for match in pattern.finditer(text if as_written else lower))
    found = []
    for start, end, kind in matches:
        if start and CONTINUES.match(text, start - 1):
            continue
        line_start = text.rfind("\n", 0, start) + 1
        line_end = text.find("\n", start)
        line = text[line_start:] if line_end < 0 else text[line_start:line_end]
        if _allowed(line, start - line_start, min(end - line_start, len(line))):
            continue
        number = text.count("\n", 0, start) + 1
        found.append(f"{path}:{number}: {kind} ({text[start:end]!r}): {line.strip()[:120]}")
    return found


def tracked_texts() -> dict[str, str]:
    """{path: text} of the tracked text files of the checkout."""
    try:
        # safe.directory: a clone owned by another user (CI runs as root) is still listed
        listed = subprocess.run(["git", "-c", f"safe.directory={ROOT}", "ls-files", "-z"],
                                cwd=ROOT, capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.CalledProcessError) as error:
        pytest.skip(f"not a git checkout ({error}): nothing lists the tracked files")
    texts = {}
    for name in listed.decode().split("\0"):
        path = ROOT / name
        if (not name or name == THIS or path.suffix.lower() in SKIPPED_SUFFIXES
                or not path.is_file()):
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        text = data.decode("utf-8", errors="replace")
        texts[name] = text
    return texts


@pytest.fixture(scope="module")
def texts() -> dict[str, str]:
    return tracked_texts()


def test_tracked_files_speak_of_the_project_only(texts):
    assert "pyproject.toml" in texts and THIS not in texts
    found = [line for path, text in sorted(texts.items()) for line in findings(path, text)]
    assert not found, (f"{len(found)} line(s) tell the story of the project's making; say what "
                       "the code does or what was measured instead (history goes into commit "
                       "messages):\n" + "\n".join(found))


def test_the_check_catches_history_and_machine_paths():
    comment, path = "# the default before issue 16", "OUT = '/work/main/runs'"
    assert findings("a.py", f"x = 1\n{comment}\n{path}\n") == [
        f"a.py:2: an issue, task or pull-request number ('issue 16'): {comment}",
        f"a.py:3: an absolute path of one machine ('/work/'): {path}",
    ]
    for line in ("measured in the fourth session", "an interrupted attempt",
                 "see ../shared/DESIGN.md", "cd /tmp/x", "from the wt31a tree",
                 "Issue #17's defects", "the lead's runs", "the 10 % the issue allows"):
        assert findings("a.md", line), line
    # the technical senses pass, and so do paths that are not one machine's
    for line in ('@pytest.fixture(scope="session")', "ort.InferenceSession(path)",
                 "self.session.run(None, x)", "subprocess.Popen(x, start_new_session=True)",
                 "ln -s ../cbmc/root/usr/bin", "the controller's branch", "~/.pyomo"):
        assert findings("a.py", line) == [], line
    # an allowed word does not let the rest of its line through
    line = 'x = scope="session"  # a session of issue 3'
    assert findings("a.py", line) == [
        f"a.py:1: a work session ('session'): {line}",
        f"a.py:1: an issue, task or pull-request number ('issue 3'): {line}",
    ]


def test_every_allowed_sense_is_still_used(texts):
    """An entry that no tracked line needs any more is dropped, so the list stays small."""
    for (_, sense), allowed in zip(ALLOWED, _ALLOWED):
        assert any(allowed.search(text) for text in texts.values()), sense
