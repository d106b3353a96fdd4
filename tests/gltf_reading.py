"""Reading binary glTF in tests: the JSON document and typed accessor arrays."""
import json
import struct

import numpy as np

COMPONENT_TYPES = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_glb(data: bytes):
    """(JSON document, accessor(i) → (count, width) array) of GLB bytes; checks the header."""
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    n_json = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n_json])
    binary = data[28 + n_json:]

    def accessor(i):
        acc = doc["accessors"][i]
        view = doc["bufferViews"][acc["bufferView"]]
        raw = np.frombuffer(binary, COMPONENT_TYPES[acc["componentType"]], acc["count"] * WIDTHS[acc["type"]],
                            view["byteOffset"])
        return raw.reshape(acc["count"], -1)

    return doc, accessor
