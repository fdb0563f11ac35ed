"""YAML -> validated config objects. Every option has a documented default; unknown keys are errors.

Errors name the file, the line and the YAML path, e.g.
``configs/spot.yaml:7: jobs[1].uv.method: 'xatals' is not one of keep, xatlas, spherical``.
"""

from pathlib import Path
from typing import Annotated, Union, get_args

import yaml
from pydantic import Field, ValidationError, model_validator

from baker.errors import ConfigError
from baker.jobs import JOB_TYPES
from baker.options import Strict
from baker.unwrap import UV


# ----------------------------------------------------------------------------------------------- jobs
Job = Annotated[Union[tuple(job_type.config for job_type in JOB_TYPES.values())], Field(discriminator="type")]


class Config(Strict):
    """A baker config file: where outputs go and the jobs to run."""

    output: str = Field("out", description="Output folder, relative to the YAML file; each job writes <output>/<name>/.")
    jobs: list[Job] = Field(min_length=1, description="The jobs, run in order; one failing does not stop the others.")

    @model_validator(mode="after")
    def _unique_names(self):
        seen = {}
        for index, job in enumerate(self.jobs):
            if job.name in seen:
                raise ValueError(f"jobs[{index}].name: {job.name!r} is already the name of jobs[{seen[job.name]}]")
            seen[job.name] = index
        return self


# --------------------------------------------------------------------------------------------- loading
# the names pydantic puts into an error's location for a union member: job types, UV methods, types
TAGS = {*JOB_TYPES, *(get_args(member.model_fields["method"].annotation)[0] for member in get_args(get_args(UV)[0])),
        "int", "tuple[int,int]", "str", "list[str]", "dict[str,str]"}


def load_config(path) -> tuple[Config, Path]:
    """Read and validate a YAML config. Returns (config, directory the config's paths are relative to).

    Raises ConfigError naming the file, the line and the YAML path of the first problems.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text(encoding="utf-8")
    try:
        root = yaml.compose(text, Loader=_UniqueKeyLoader)
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config is a mapping with 'jobs:' (and optionally 'output:')")
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        lines = [_describe(path, root, error) for error in exc.errors(include_url=False)]
        raise ConfigError("\n".join(lines)) from None
    return config, path.parent.resolve()


def config_schema() -> dict:
    """JSON Schema of the config (for editors' YAML validation)."""
    schema = Config.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "baker config"
    return schema


def _describe(path, root, error) -> str:
    """One pydantic error as 'file:line: yaml.path: message'."""
    loc = [part for part in error["loc"] if part not in TAGS and not (isinstance(part, str) and part.startswith(("function-", "tagged-union")))]
    kind, ctx, value = error["type"], error.get("ctx", {}), error.get("input")
    if kind == "union_tag_invalid":
        loc.append(ctx["discriminator"].strip("'"))
        allowed = ctx["expected_tags"].replace("'", "")
        message = f"{ctx['tag']!r} is not one of {allowed}"
    elif kind == "union_tag_not_found":
        loc.append(ctx["discriminator"].strip("'"))
        message = "is required"
    elif kind == "literal_error":
        allowed = ctx["expected"].replace("'", "").replace(" or ", ", ")
        message = f"{value!r} is not one of {allowed}"
    elif kind == "extra_forbidden":
        message = "unknown key"
    elif kind == "missing":
        message = "is required"
    else:
        message = error["msg"].removeprefix("Value error, ")
        if "already the name of" in message:  # the model-level check names its own path
            return f"{path}: {message}"
    dotted = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    line = _line_of(root, loc)
    where = f"{path}:{line}" if line else f"{path}"
    return f"{where}: {dotted or '(top level)'}: {message}"


def _line_of(node, loc):
    """1-based line of the YAML node at ``loc`` (or of its deepest existing parent)."""
    line = None
    for part in loc:
        if node is None:
            break
        line = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            node = next((value for key, value in node.value if key.value == part), None)
            if node is None:  # an unknown or missing key: point at the key itself if present
                return line
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            node = node.value[part]
        else:
            node = None
    return node.start_mark.line + 1 if node is not None else line


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects a key given twice in one mapping (YAML would silently keep the last)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)
