"""JSON Schemas of the format, generated from the pydantic models in :mod:`locodata.format.models`.

``python -m locodata.format.schemas`` (re)writes ``schemas/*.schema.json`` in the source tree;
``python -m locodata.format.schemas --check`` exits 1 when a file there differs from the models (the
test suite runs it, so the published schemas cannot drift from the code).

Example:
    >>> sorted(schemas())
    ['feature', 'manifest', 'provenance', 'robot']
    >>> schemas()["robot"]["title"]
    'RobotSpec'
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from locodata.format.models import FORMAT_VERSION, FeatureSpec, Manifest, Provenance, RobotSpec

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
MODELS: dict[str, type[BaseModel]] = {
    "manifest": Manifest,
    "robot": RobotSpec,
    "feature": FeatureSpec,
    "provenance": Provenance,
}
#: ``schemas/`` beside the package in a source checkout.
DEFAULT_DIR = Path(__file__).resolve().parents[2] / "schemas"


def schemas() -> dict[str, dict[str, Any]]:
    """Every schema, by short name (the file is ``<name>.schema.json``)."""
    out = {}
    for name, model in MODELS.items():
        body = model.model_json_schema(mode="validation")
        if name == "manifest":  # defaults in the models, but every manifest MUST state them
            body["required"] = ["format", "format_version",
                                *[r for r in body.get("required", []) if r not in
                                  ("format", "format_version")]]
            body["properties"]["format_version"]["pattern"] = r"^[0-9]+\.[0-9]+$"
        out[name] = {
            "$schema": JSON_SCHEMA_DIALECT,
            "$comment": f"locodata format {FORMAT_VERSION}; generated from"
                        " locodata.format.models by `python -m locodata.format.schemas` - do not"
                        " edit by hand",
            **body,
        }
    return out


def render(schema: dict[str, Any]) -> str:
    """The exact text written to a schema file."""
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def write_schemas(directory: str | Path = DEFAULT_DIR) -> list[Path]:
    """Write every schema into ``directory``; returns the files written."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, schema in schemas().items():
        path = directory / f"{name}.schema.json"
        path.write_text(render(schema), encoding="utf-8")
        written.append(path)
    return written


def _parsed(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        return None


def check_schemas(directory: str | Path = DEFAULT_DIR) -> list[str]:
    """One line per schema file in ``directory`` that is missing or differs from the models."""
    directory = Path(directory)
    problems = []
    for name, schema in schemas().items():
        path = directory / f"{name}.schema.json"
        if not path.exists():
            problems.append(f"{path}: missing")
        elif _parsed(path) != json.loads(render(schema)):  # the content, not its formatting
            problems.append(f"{path}: differs from locodata.format.models")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m locodata.format.schemas", description=__doc__)
    parser.add_argument("--check", action="store_true", help="exit 1 if the files have drifted")
    parser.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="schemas folder")
    args = parser.parse_args(argv)
    if args.check:
        problems = check_schemas(args.dir)
        for line in problems:
            print(line, file=sys.stderr)
        if problems:
            print("run `python -m locodata.format.schemas` to regenerate", file=sys.stderr)
            return 1
        print(f"ok: {args.dir} matches locodata.format.models")
        return 0
    for path in write_schemas(args.dir):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
