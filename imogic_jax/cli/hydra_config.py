"""What the command-line tools share: the Hydra configuration and the one-line error exit.

`plain` turns a composed configuration into plain dicts: the library never sees a DictConfig.
"""

import sys
from pathlib import Path
from typing import NoReturn

from omegaconf import DictConfig, OmegaConf

import imogic_jax


def config_dir() -> str:
    """The Hydra configuration: `imogic_jax/conf` in an installed wheel, `conf/` in a checkout."""
    package = Path(imogic_jax.__file__).resolve().parent
    for candidate in (package / "conf", package.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return str(candidate)
    raise FileNotFoundError(f"no Hydra configuration (config.yaml) in {package / 'conf'} or {package.parent / 'conf'}")


CONFIG_DIR = config_dir()


def plain(cfg: DictConfig) -> dict:
    """The composed configuration as plain, resolved dicts; MissingMandatoryValue for a `???` left."""
    container = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    assert isinstance(container, dict)  # the root of a Hydra config is a mapping
    return {str(key): value for key, value in container.items()}


def compose(config_name: str, overrides: tuple[str, ...]) -> dict:
    """`config_name` of `CONFIG_DIR` with `overrides`, as `plain` dicts (for notebooks and tests)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return plain(hydra_compose(config_name, overrides=list(overrides)))


def fail(program: str, error: Exception | str, status: int = 2) -> NoReturn:
    """Prints `PROGRAM: error: ERROR` on stderr and exits with `status` (2: a refused input)."""
    print(f"{program}: error: {error}", file=sys.stderr, flush=True)
    raise SystemExit(status)
