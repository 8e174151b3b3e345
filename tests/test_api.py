"""The documented Python API: every Python block of the README and of docs/api.md runs as written,
and every public name (apexdp_opt.__all__) exists and says what it is."""
import inspect
import os
import re

import pytest

import apexdp_opt
from conftest import REPO

# the README's example first (test_first_example reads it), then the API page's
BLOCKS = [block for page in ("README.md", "docs/api.md") for block in
          re.findall(r"```python\n(.*?)```", (REPO / page).read_text(encoding="utf-8"), flags=re.S)]


def test_readme_and_api_page_have_their_examples():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_python_block_runs(k, shared, tmp_path, monkeypatch, capsys):
    """Each block on its own, from a working folder beside `shared` (as in a clone next to ../shared)."""
    work = tmp_path / "clone"
    work.mkdir()
    os.symlink(shared, tmp_path / "shared")
    monkeypatch.chdir(work)
    exec(compile(BLOCKS[k], f"python block {k + 1} (README.md, then docs/api.md)", "exec"), {"__name__": "__readme__"})
    assert capsys.readouterr().out.strip(), "an example should show its result"


def test_first_example_prints_every_method_solved(shared, tmp_path, monkeypatch, capsys):
    work = tmp_path / "clone"
    work.mkdir()
    os.symlink(shared, tmp_path / "shared")
    monkeypatch.chdir(work)
    exec(compile(BLOCKS[0], "README.md python block 1", "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    for method in apexdp_opt.METHODS:
        assert re.search(rf"^{method} +solved +lap \d+\.\d{{4}} s", out, flags=re.M), out
    assert (work / "monza_speed.png").stat().st_size > 10_000


def test_public_names_exist_and_have_docstrings():
    for name in apexdp_opt.__all__:
        obj = getattr(apexdp_opt, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), f"{name} has no docstring"
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                target = member.fget if isinstance(member, property) else getattr(member, "__func__", member)
                if callable(target):
                    assert inspect.getdoc(target), f"{name}.{attr} has no docstring"


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        apexdp_opt.nothing_here  # noqa: B018


def test_formulations_ship_inside_the_package_and_depend_one_way():
    import apexdp_opt.formulations as f
    assert f.__name__ == "apexdp_opt.formulations"
    for path in (REPO / "formulations").glob("*.py"):
        assert "methods" not in path.read_text(), path  # the core never sees who calls it


def test_the_package_loads_matplotlib_and_the_continuous_optimum_on_first_use():
    """`import apexdp_opt` (every CLI command's start) loads neither matplotlib nor scipy.integrate
    (the continuous optimum's); each public name of theirs resolves on first use, and dir() lists them."""
    import subprocess
    import sys

    code = ("import sys, apexdp_opt\n"
            "print(sorted(m for m in ('matplotlib', 'scipy.integrate', 'apexdp_opt.continuous') if m in sys.modules))\n"
            "assert apexdp_opt.line_optimum.__module__ == 'apexdp_opt.continuous'\n"
            "assert 'scipy.integrate' in sys.modules and set(apexdp_opt.__all__) <= set(dir(apexdp_opt))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True).stdout
    assert out.strip() == "[]"
