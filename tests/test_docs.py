"""The documentation: a short README, a configuration reference that matches the code, links that resolve."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from aac_torch.config_reference import parameter_docs, reference
from aac_torch.config_schema import NODES, SCHEMAS

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def test_the_readme_is_at_most_10_kb():
    assert len((REPO / "README.md").read_bytes()) <= 10 * 1024


def test_the_configuration_reference_is_current():
    """Regenerate with: python -m aac_torch.config_reference > docs/configuration.md"""
    assert (REPO / "docs" / "configuration.md").read_text() == reference()


def test_every_key_of_every_schema_has_a_description():
    schemas = [schema for options in SCHEMAS.values() for schema in options.values()] + list(NODES.values())
    for schema in schemas:
        cls = getattr(schema, "__aac_class__", None)
        if cls is None:
            continue
        documented = parameter_docs(cls)
        keys = [name for name in schema.__dataclass_fields__ if name != "_target_"]
        missing = [key for key in keys if not documented.get(key, ("", ""))[1]]
        assert not missing, f"{cls.__name__}'s docstring lacks Parameters entries for {missing}"


def test_parameter_docs_reads_a_numpydoc_section():
    class Example:
        """Summary.

        Parameters
        ----------
        alpha : float
            The first gain. More on it.
        beta, gamma : int
            Two counts.

        Returns
        -------
        nothing
        """

    assert parameter_docs(Example) == {"alpha": ("float", "The first gain."), "beta": ("int", "Two counts."),
                                       "gamma": ("int", "Two counts.")}


@pytest.mark.parametrize("page", PAGES, ids=[page.name for page in PAGES])
def test_relative_links_resolve(page):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), f"{page.name} links to {target}, which does not exist"


def test_cli_help_lists_the_users_groups_not_the_schemas():
    process = subprocess.run([sys.executable, "-m", "aac_torch", "--help"], capture_output=True, text=True,
                             timeout=120)
    assert process.returncode == 0, process.stderr
    groups = process.stdout.split("Config groups (group=option):\n", 1)[1].split("\n\n", 1)[0]
    listed = {line.split()[0] for line in groups.splitlines()}
    assert listed == set(SCHEMAS) | {"experiment", "hparams_search"}
    assert "schema" not in process.stdout
    assert re.search(r"^  experiment\s+ibvs_paper, linear_optimal, wmr_paper$", groups, re.M)


DOC_CODE = [page for page in PAGES[1:] if "```python" in page.read_text()]  # the README's: test_api.py


@pytest.mark.parametrize("page", DOC_CODE, ids=[page.name for page in DOC_CODE])
def test_the_python_blocks_of_a_page_run_in_order(page, tmp_path):
    """A page's ```python blocks, run one after the other in one interpreter, as a reader would paste them."""
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), re.S)
    process = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True,
                             text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert process.returncode == 0, process.stderr
