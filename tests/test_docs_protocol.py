"""docs/protocol.md documents every message and every field of agents/messages.py."""

import inspect
from pathlib import Path

import msgspec

from agents import messages

DOC = (Path(__file__).resolve().parent.parent / "docs" / "protocol.md").read_text()


def wire_structs():
    return [
        obj
        for _, obj in inspect.getmembers(messages, inspect.isclass)
        if issubclass(obj, msgspec.Struct) and obj.__module__ == messages.__name__ and not obj.__name__.startswith("_")
    ]


def test_every_message_and_field_is_documented():
    missing = []
    for struct in wire_structs():
        if f"### {struct.__name__}" not in DOC and f"`{struct.__name__}`" not in DOC and struct.__name__ not in DOC:
            missing.append(struct.__name__)
        for field in struct.__struct_fields__:
            if f"`{field}`" not in DOC:
                missing.append(f"{struct.__name__}.{field}")
    assert not missing, f"document these in docs/protocol.md: {missing}"


def test_the_documented_schema_version_is_the_code_s():
    assert f"schema **{messages.SCHEMA_VERSION}**" in DOC


def test_the_python_example_sends_the_whole_header():
    example = DOC[DOC.index("## Example: switch the mode from any Python") :]
    header_line = next(line for line in example.splitlines() if line.strip().startswith("header = {"))
    missing = [f for f in messages.HEADER_FIELDS if f'"{f}"' not in header_line]
    assert not missing, f"the example leaves out {missing}, which decoding requires"
