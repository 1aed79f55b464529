"""API types that several domains' answers share."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

# a point or a vector in the plane: two numbers (a list in the document, not a tuple, which OpenAPI 3.1
# writes as prefixItems and some validators still read as a 3.0 ``items`` list, invalid there)
XY = Annotated[list[float], Field(min_length=2, max_length=2)]
