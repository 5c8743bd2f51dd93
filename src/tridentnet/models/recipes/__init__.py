"""Named training recipes, each a config file beside this module: ``reference.yaml`` (the authors' math exactly;
``ModelConfig()`` is its model) and ``default.yaml`` (what trains best here).

A recipe fixes the model's numerical choices (bounds, plan scaling, loss balance), the optimiser's
schedule and the training length. It is saved with the weights (``ModelConfig.recipe``) and reported by
``evaluate``. Every departure of ``default`` from ``reference`` is listed in docs/decisions.md and measured
in the recipe notebook (docs/decisions.md). ``tridentnet train --recipe NAME --print-config`` shows a recipe applied.
"""

from __future__ import annotations

import dataclasses
from importlib.resources import files
from typing import Any, Literal, cast, get_args

from tridentnet.errors import TridentError
from tridentnet.models.config import ModelConfig


def _read_recipes() -> dict[str, dict[str, Any]]:
    """The recipe files beside this module, by name (``<name>.yaml``)."""
    import yaml

    folder = files("tridentnet.models.recipes")
    return {name: yaml.safe_load(folder.joinpath(f"{name}.yaml").read_text(encoding="utf-8"))
            for name in ("reference", "default")}


RECIPES: dict[str, dict[str, Any]] = _read_recipes()  # the files, read once
RecipeName = Literal["reference", "default"]
RECIPE_NAMES: tuple[str, ...] = get_args(RecipeName)
assert set(RECIPE_NAMES) == set(RECIPES)


def _replace(config: Any, changes: dict[str, Any]) -> Any:
    """A copy of a (nested) frozen dataclass with ``changes`` applied; nested dicts replace nested fields."""
    fields = {}
    for key, value in changes.items():
        current = getattr(config, key)
        fields[key] = _replace(current, value) if dataclasses.is_dataclass(current) and isinstance(value, dict) \
            else value
    return dataclasses.replace(config, **fields)


def _recipe(name: str) -> dict[str, Any]:
    if name not in RECIPES:
        raise TridentError(f"unknown recipe {name!r}; choose one of {', '.join(RECIPE_NAMES)}")
    return RECIPES[name]


def recipe_model(name: str, base: ModelConfig | None = None) -> ModelConfig:
    """``base`` (default: the default ModelConfig) with recipe ``name``'s model choices."""
    recipe = _recipe(name)
    return cast(ModelConfig, _replace(base or ModelConfig(), {**recipe["model"], "recipe": name}))


def recipe_part(name: str, part: str, base: Any) -> Any:
    """``base`` (an OptimConfig for part "optim", an AugmentConfig for "augment") with recipe ``name``'s choices."""
    recipe = _recipe(name)
    return _replace(base, recipe[part])


def saved_recipe_part(recipe: str, part: str, base: Any) -> Any:
    """``base`` with the choices for ``part`` of a saved recipe name's base recipe ("default",
    "default+dropout=0.3", ...); ``base`` unchanged for a config made by hand ("custom")."""
    name = recipe.split("+", 1)[0]
    return recipe_part(name, part, base) if name in RECIPES else base


def recipe_length(name: str) -> tuple[int | None, int | None]:
    """The training length of recipe ``name`` as (epochs, steps), one of them None: what `tridentnet train
    --recipe NAME` trains without --epochs or --steps (a length in steps: the fewest whole epochs that make it)."""
    recipe = _recipe(name)
    return recipe.get("epochs"), recipe.get("steps")

