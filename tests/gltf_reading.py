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

    def read(view_index, component, count):
        return np.frombuffer(binary, COMPONENT_TYPES[component], count, doc["bufferViews"][view_index]["byteOffset"])

    def accessor(i):
        """The accessor's values, a sparse one expanded (zeros where it stores none)."""
        acc = doc["accessors"][i]
        width = WIDTHS[acc["type"]]
        dtype = COMPONENT_TYPES[acc["componentType"]]
        if "bufferView" in acc:
            out = read(acc["bufferView"], acc["componentType"], acc["count"] * width).reshape(acc["count"], -1)
        else:
            out = np.zeros((acc["count"], width), dtype)
        if "sparse" in acc:
            sparse = acc["sparse"]
            rows = read(sparse["indices"]["bufferView"], sparse["indices"]["componentType"], sparse["count"])
            values = read(sparse["values"]["bufferView"], acc["componentType"], sparse["count"] * width)
            out = out.copy()
            out[rows.astype(np.int64)] = values.reshape(-1, width)
        return out

    return doc, accessor
