"""The packaged Hydra configs composed from Python, as ``aac-run`` composes them from the command line."""

from __future__ import annotations

import contextlib
import importlib.util
import re
from pathlib import Path
from typing import Iterable, Iterator

import yaml

from hydra import compose as hydra_compose
from hydra import initialize_config_module
from hydra.errors import (CompactHydraException, ConfigCompositionException, MissingConfigException,
                          OverrideParseException)
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from aac_torch.errors import ConfigError, one_line

CONFIG_MODULE = "aac_torch.conf"  # the repository's conf/, mapped into the package at build time (pyproject.toml)


class CompositionError(ConfigError):
    """A config that Hydra could not compose; the message is Hydra's reason, on one line after the key."""

    def __init__(self, key: str, reason: str):
        ValueError.__init__(self, f"{key}: {reason}")
        self.key, self.expected, self.got = key, reason, None


def composition_error(error: CompactHydraException) -> CompositionError:
    """Hydra's report of a config that did not compose, as a ConfigError on the key it names."""
    if isinstance(error, OverrideParseException):
        return CompositionError(error.override, str(error).splitlines()[0])
    if isinstance(error, MissingConfigException) and error.missing_cfg_file and error.options is not None:
        group = error.missing_cfg_file.rpartition("/")[0] or error.missing_cfg_file
        options = ", ".join(error.options)
        return CompositionError(group, f"Could not find '{error.missing_cfg_file}' (options: {options})")
    cause = error.__cause__ or error.__context__  # a yaml that does not fit its schema comes as the context
    if isinstance(cause, OmegaConfBaseException) and cause.full_key:
        where = re.match(r"In '([^']+)'", str(error))  # the yaml file that brought the key, if it was one
        reason = str(cause).splitlines()[0]  # the lines below repeat the key and name the schema's class
        if "is not in struct" in reason:  # a free-form node (solver.options) that does not hold the key yet
            reason += f": add it with +{cause.full_key}=..."
        return CompositionError(cause.full_key, reason + (f" (in {where.group(1)}.yaml)" if where else ""))
    return CompositionError("config", " ".join(line.strip() for line in str(error).splitlines() if line.strip()))


@contextlib.contextmanager
def hydra_reports_its_failures() -> Iterator[None]:
    """Within the block, an error that Hydra or OmegaConf raise while composing a config that is not one of Hydra's
    reports (OmegaConf's AssertionError for ``+camera.focal_length=1`` where camera is null, a TypeError from
    Hydra's defaults list for ``plant=[1]``) comes as Hydra's ConfigCompositionException with its first line, so
    that it is reported as any config that does not compose. Hydra's own reports, and the ValueError, yaml and OS
    errors that the CLI tells apart, pass as they are."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl  # noqa: PLC0415 - Hydra's own, imported already

    original = ConfigLoaderImpl.load_configuration

    def load_configuration(self, *args, **kwargs):
        try:
            return original(self, *args, **kwargs)
        except (CompactHydraException, ValueError, OSError, yaml.YAMLError):
            raise
        except Exception as error:  # noqa: BLE001 - the failure of a composition, whatever its type
            raise ConfigCompositionException(f"the config does not compose: {one_line(error)}") from error

    ConfigLoaderImpl.load_configuration = load_configuration
    try:
        yield
    finally:
        ConfigLoaderImpl.load_configuration = original


def expose_launcher() -> None:
    """Make Hydra's plugin scan find ``hydra/launcher=batched`` (hydra_plugins/aac_batched_launcher) in an editable
    install too, before Hydra starts: setuptools' editable finder imports the plugin but lists nothing under the
    namespace package hydra_plugins, which is what the scan walks (a wheel puts the plugin in
    site-packages/hydra_plugins, on the path already)."""
    import hydra_plugins  # noqa: PLC0415 - the namespace package of Hydra's plugins

    spec = importlib.util.find_spec("hydra_plugins.aac_batched_launcher")
    if spec is not None and spec.origin is not None:
        folder = str(Path(spec.origin).parent.parent)
        if folder not in list(hydra_plugins.__path__):
            hydra_plugins.__path__.append(folder)


def compose(*overrides: str, config_dirs: str | Path | Iterable[str | Path] = (),
            return_hydra_config: bool = False) -> DictConfig:
    """The config of ``aac-run <overrides>``: conf/config.yaml with its groups and the overrides applied.

    Parameters
    ----------
    *overrides : str
        Command-line overrides, e.g. ``"experiment=ibvs_paper"``, ``"critic.gamma_c=5"``, ``"+plant.mass=3"``.
    config_dirs : str, Path or an iterable of them
        Folders of the user's own options, searched before the packaged ones (``aac-run --config-dir``).
    return_hydra_config : bool
        Whether the config holds Hydra's own node ``hydra`` too, its interpolations unresolved (what
        ``aac-run --cfg all`` shows).

    Raises
    ------
    CompositionError
        A ConfigError, on a config that does not compose: an unknown key, a value of the wrong type, a missing option.
    """
    expose_launcher()
    wrong = next((override for override in overrides if not isinstance(override, str)), None)
    if wrong is not None:  # compose(["t_final=2"]): a list where its strings go
        raise ConfigError("overrides", "strings such as 't_final=2', each its own argument (compose(*overrides))",
                          wrong)
    folders = [config_dirs] if isinstance(config_dirs, (str, Path)) else list(config_dirs)  # one folder, or several
    missing = [str(folder) for folder in folders if not Path(folder).is_dir()]
    if missing:
        raise ConfigError("config_dirs", "folders of configs that exist", missing)
    search = [f"file://{Path(folder).resolve()}" for folder in folders]
    arguments = list(overrides) + ([f"hydra.searchpath=[{','.join(search)}]"] if search else [])
    try:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base=None), hydra_reports_its_failures():
            return hydra_compose(config_name="config", overrides=arguments, return_hydra_config=return_hydra_config)
    except CompactHydraException as error:
        raise composition_error(error) from None
    except ValueError as error:  # e.g. experiment=null (~experiment removes a group)
        if isinstance(error, ConfigError):
            raise
        raise CompositionError("overrides", str(error).splitlines()[0]) from None
