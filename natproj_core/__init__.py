"""natproj_core: the method (maps, digital twin, natset, projection) as typed functions and small dataclasses."""
