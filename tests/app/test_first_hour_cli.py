"""A new operator's first hour (issue 26), the command line: --version, `bench --help` exiting 0, and the README's
install line giving the CPU build of torch on any machine (PyTorch's CPU wheel index)."""
from __future__ import annotations

import importlib.metadata
import re
from pathlib import Path

from app import cli

README = Path(__file__).resolve().parents[2] / "README.md"


def test_version_prints_the_package_version(capsys) -> None:
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"followme {importlib.metadata.version('followme')}"


def test_bench_help_lists_the_benchmarks_and_exits_0(capsys) -> None:
    assert cli.main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in cli.BENCHES)
    assert cli.main(["bench"]) == 2  # no benchmark named: a usage error, with the list
    assert "reacquire" in capsys.readouterr().err


def test_the_readme_install_line_takes_torch_from_the_cpu_index() -> None:
    text = README.read_text(encoding="utf-8")
    block = re.search(r"## Install and run the demo\s+```bash\n(.+?)```", text, re.DOTALL)
    assert block is not None
    first = block.group(1).strip().splitlines()[0]
    assert "torch==" in first and "download.pytorch.org/whl/cpu" in first, first
    assert "followme demo" in first
