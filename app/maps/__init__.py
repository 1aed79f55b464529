"""The versioned map: poles' states by version, publishing, reading back, diffs, GeoJSON."""
