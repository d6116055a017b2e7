"""Recorded files read the way any MCAP tool would: the ``mcap`` reader, every message validated against its
channel's JSON Schema, the bus messages decoded by the decoder their channel's encoding names."""

from __future__ import annotations

import json

import jsonschema
from mcap.reader import make_reader

from services import recordings
from shared import messages


def recorded_messages(path: str) -> dict[str, list]:
    """Every bus message of one file by schema name; every message of every channel (the Foxglove ones too)
    validated against its channel's JSON Schema."""
    found: dict[str, list] = {}
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            json_schema = json.loads(schema.data)
            jsonschema.validators.validator_for(json_schema)(json_schema).validate(json.loads(message.data))
            name = schema.name.split("/")[0]
            if name in messages.SCHEMAS:
                decode = recordings.DECODERS[channel.message_encoding]
                found.setdefault(name, []).append(decode(message.data, messages.SCHEMAS[name]))
    return found
