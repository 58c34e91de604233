#!/usr/bin/env python3
"""sha256 over a safetensors file's tensors (name, dtype, shape, bytes), in
name order, ignoring the header's key order and metadata."""
import hashlib
import json
import struct
import sys

with open(sys.argv[1], "rb") as f:
    blob = f.read()
n = struct.unpack("<Q", blob[:8])[0]
header = json.loads(blob[8:8 + n])
data = blob[8 + n:]
h = hashlib.sha256()
for name in sorted(k for k in header if k != "__metadata__"):
    t = header[name]
    a, b = t["data_offsets"]
    h.update(f"{name}|{t['dtype']}|{t['shape']}|".encode())
    h.update(data[a:b])
print(h.hexdigest())
