"""Every fenced code block of README.md and docs/*.md runs in the suite (issue 27, item 6).

Python blocks run as written, each in a fresh namespace with a temporary working directory
(so `runs/...` lands there; torch on one thread). Bash blocks: every `wayfinder ...` command
is parsed by the real `build_parser()` (no abbreviated flags) and the cheap ones (`_runs`)
also run in process; every other command must be in ALLOWED, with the reason it is not
run; `export NAME=VALUE` sets NAME for the commands after it. One substitution in both:
the model-server address `127.0.0.1:11434` / `127.0.0.1:8000` becomes the loopback fake
server's (tests/highlevel/fake_llm_server.py). A placeholder (`<run>`, `...`, `HOST`) in a
bash command fails.
"""

from __future__ import annotations

import argparse
import re
import shlex
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
from fake_llm_server import FakeLLMServer

from wayfinder_jax.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LANGUAGES = ("python", "bash")
SERVER_ADDRESSES = ("127.0.0.1:11434", "127.0.0.1:8000")
PLACEHOLDER = re.compile(r"<[^<>]*>|\.\.\.|\bHOST\b")
ALLOWED = {
    ("python", "-m", "pip"): "installs packages: the suite runs in the installed environment",
    ("python", "-m", "pytest"): "runs the suite this test is part of",
    ("ollama",): "a live model server; the fake server stands in for it",
    ("vllm",): "a live model server (a GPU); the fake server stands in for it",
    ("cp",): "copies a finished hour-long training run into the repository",
}
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})(.*)$")
COMMENT = re.compile(r"(?:^|\s)#.*")


@dataclass(frozen=True)
class Block:
    path: str  # relative to the repository root
    line: int  # of the opening fence, 1-based
    lang: str
    code: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}"


def extract_blocks(text: str, path: str) -> list[Block]:
    """The fenced blocks of a Markdown text, in order; ValueError on an unclosed fence."""
    blocks, fence = [], None
    for number, line in enumerate(text.splitlines(), 1):
        m = FENCE.match(line)
        if fence is None:
            if m:
                fence, start, lang, body = m[2], number, m[3].strip(), []
        elif m and m[2][0] == fence[0] and len(m[2]) >= len(fence) and not m[3].strip():
            blocks.append(Block(path, start, lang, textwrap.dedent("\n".join(body)) + "\n"))
            fence = None
        else:
            body.append(line)
    if fence is not None:
        raise ValueError(f"{path}:{start}: the code fence is never closed")
    return blocks


BLOCKS = [b for doc in DOCS for b in extract_blocks(doc.read_text(), str(doc.relative_to(ROOT)))]


def _at_fake_server(text: str, url: str) -> str:
    for address in SERVER_ADDRESSES:
        text = text.replace(address, url.removeprefix("http://"))
    return text


@pytest.fixture(scope="module")
def fake_url():
    """The fake server, serving the docs' models and wanting the README's vLLM `--api-key`."""
    models = {"gemma3:27b": ["completion", "vision"],
              "google/gemma-3-27b-it": ["completion", "vision"]}
    with FakeLLMServer(models=models, api_key="token-abc123") as srv:
        yield srv.url
        assert srv.problems == []


def test_extract_blocks_reads_fences_and_languages():
    text = ("intro\n```python\nx = 1\n```\n- item\n\n  ```bash\n  wayfinder maps\n  ```\n"
            "````\n```python\ninner\n```\n````\n")
    blocks = extract_blocks(text, "t.md")
    assert [(b.line, b.lang, b.code) for b in blocks] == [
        (2, "python", "x = 1\n"), (7, "bash", "wayfinder maps\n"),
        (10, "", "```python\ninner\n```\n")]
    with pytest.raises(ValueError, match="t.md:1: the code fence is never closed"):
        extract_blocks("```bash\nwayfinder maps\n", "t.md")


def test_every_block_is_found_and_has_a_known_language():
    counts = {}
    for doc in DOCS:
        text = doc.read_text()
        fences = sum(1 for line in text.splitlines() if FENCE.match(line))
        found = extract_blocks(text, doc.name)
        assert 2 * len(found) == fences, doc  # no fence missed or paired wrongly
        counts[str(doc.relative_to(ROOT))] = len(found)
    for path in ("README.md", "docs/ecosystem.md", "docs/maps.md", "docs/policy.md"):
        assert counts[path] > 0, path
    unknown = [f"{b} ({b.lang or 'no language'})" for b in BLOCKS if b.lang not in LANGUAGES]
    assert not unknown, f"code blocks without a known language {LANGUAGES}: {unknown}"


@pytest.fixture
def one_torch_thread():
    """Torch on one thread: on busy cores its OpenMP pool spins (an SB3 DQN update takes
    1 s instead of 0.05 s)."""
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


SLOW_LIBRARIES = ("gymnax", "stable_baselines3")
"""Blocks that use these compile a whole rollout or train (8 s each): `slow`."""


@pytest.mark.parametrize("block", [
    pytest.param(b, marks=pytest.mark.slow) if any(lib in b.code for lib in SLOW_LIBRARIES)
    else b for b in BLOCKS if b.lang == "python"], ids=str)
def test_python_block_runs(block, tmp_path, monkeypatch, fake_url, request):
    if "stable_baselines3" in block.code:
        request.getfixturevalue("one_torch_thread")
    monkeypatch.chdir(tmp_path)
    code = "\n" * block.line + _at_fake_server(block.code, fake_url)  # tracebacks: file lines
    exec(compile(code, block.path, "exec"), {"__name__": "__main__"})


def _commands(block: Block) -> list[list[str]]:
    """Each command of a bash block as argv: continuations joined, comments dropped, split
    at `&&`, `||`, `;`, `|` and `&`."""
    commands = []
    for line in block.code.replace("\\\n", " ").splitlines():
        argv = []
        for token in [*shlex.split(COMMENT.sub("", line)), "&&"]:
            if token in ("&&", "||", ";", "|", "&"):
                if argv:
                    commands.append(argv)
                argv = []
            else:
                argv.append(token)
    return commands


def _runs(args: list[str]) -> bool:
    """The commands cheap enough to run here: a listing, a summary, a server check."""
    return args in (["maps"], ["paths", "--map", "neighborhood"]) or args[:2] == ["llm", "check"]


def _strict(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """`parser` and its subparsers taking no abbreviations, so a renamed flag's old name
    fails even when it is a prefix of the new one."""
    parser.allow_abbrev = False
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _strict(sub)
    return parser


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.lang == "bash"], ids=str)
def test_bash_block_commands(block, monkeypatch, capsys, fake_url):
    for argv in _commands(block):
        where = f"{block}: `{shlex.join(argv)}`"
        assert not [t for t in argv if PLACEHOLDER.search(t)], f"{where} has a placeholder"
        if argv[:2] == ["nice", "-n"]:
            argv = argv[3:]
        if argv[0] == "export":
            name, _, value = argv[1].partition("=")
            monkeypatch.setenv(name, value)
        elif argv[0] == "wayfinder":
            args = [_at_fake_server(a, fake_url) for a in argv[1:]]
            try:
                _strict(build_parser()).parse_args(args)
            except SystemExit:
                error = capsys.readouterr().err.strip().splitlines()[-1]
                pytest.fail(f"{where} does not parse: {error}")
            if _runs(args):
                assert main(args) == 0, f"{where} failed: {capsys.readouterr()}"
        else:
            assert any(tuple(argv[:len(k)]) == k for k in ALLOWED), \
                f"{where}: not a wayfinder command and not in ALLOWED"
