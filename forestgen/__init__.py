"""forestgen: procedural forest scenes written as USD (point processes, tree meshes, terrain).

Never imports Open3D. The USD file it writes is the contract with ``uasim.scenes``: everything downstream
needs (tree table, trunk radii, semantics, generator parameters) is readable from the file alone.
"""

from uasim._lazy import lazy_exports

_EXPORTS = {
    # point processes
    "PROCESSES": "uasim.forestgen.points",
    "generate_positions": "uasim.forestgen.points",
    # species and tree meshes
    "SPECIES": "uasim.forestgen.species",
    "Species": "uasim.forestgen.species",
    "TreePrototype": "uasim.forestgen.species",
    "get_species": "uasim.forestgen.species",
    # forests
    "ForestConfig": "uasim.forestgen.forest",
    "Forest": "uasim.forestgen.forest",
    "TreeTable": "uasim.forestgen.forest",
    "generate_forest": "uasim.forestgen.forest",
    # USD
    "write_usd": "uasim.forestgen.usd",
    "open_stage": "uasim.forestgen.usd",
    "read_tree_table": "uasim.forestgen.usd",
    "scene_info": "uasim.forestgen.usd",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
