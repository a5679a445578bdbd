"""Where an ITS run's starting weights come from: ``lower_init`` and ``upper_init``.

Either may be a checkpoint path or a registry URI, ``models:/NAME@ALIAS`` or
``models:/NAME/VERSION``. A URI is resolved once, before any actor starts, into the
checkpoint that version registers (downloaded into ``$DLDRL_HOME/models``, as
``dldrl solve`` does), so that a run can start from a model pulled from the registry
and a Ray job need not upload the file in its working directory. A path is made
absolute, because the actors may run in another directory than the driver.
"""

from __future__ import annotations

import dataclasses
import os
from typing import TypeVar

from models.errors import InputError
from models.training.config import TrainingSetup

C = TypeVar("C", bound=TrainingSetup)


def located_inits(config: C, tracking_uri: str | None) -> C:
    """``config`` with ``lower_init`` and ``upper_init`` each an absolute path of an
    existing file: a relative path taken from the working directory, a ``models:/`` URI
    resolved in the registry at ``tracking_uri`` (default: the project's). Raises
    :class:`InputError` naming the key for a missing file or an unknown model."""
    lower = _located("lower_init", config.lower_init, tracking_uri)
    upper = _located("upper_init", config.upper_init, tracking_uri)
    return dataclasses.replace(config, lower_init=lower, upper_init=upper)


def _located(key: str, given: str, tracking_uri: str | None) -> str:
    from pipeline.tracking.registry import is_model_uri, resolve_model

    if not given:
        return given  # the layer starts from its seeded initialisation
    if is_model_uri(given):
        try:
            return str(resolve_model(given, tracking_uri).resolve())
        except InputError as exc:
            raise InputError(f"{key} {given!r}: {exc}") from None
    path = os.path.abspath(given)
    if not os.path.isfile(path):
        raise InputError(f"{key} {given!r}: no such file ({path})")
    return path
