"""Procedural watertight objects for the ten CAT10 categories, and the `random_urdfs` category.

Every mesh is in metres, in its object frame: the origin is the centre of the mesh's axis-aligned
bounding box and +z is up in the object's natural resting pose on a table (bottles, cups, bowls,
mugs, caps and shampoo stand upright; books, phones, hammers and scissors lie flat). Meshes are
built without booleans (manifold3d is not installed): each part is a single watertight solid (a
revolved (r, z) profile, a swept tube, or a convex hull) and a multi-part object is the
concatenation of its parts. Parts overlap where they join (a mug's handle ends sit inside the wall,
a hammer's handle runs into the head), so the union is watertight with consistent outward winding,
but `mesh.volume` counts the overlaps twice and the overlapping faces lie inside the solid. That is
fine for rendering (rays hit the outer surface first) and for physics (each part is a closed solid).

Open containers (cup, bowl, mug, the cap's crown) are thin shells: one closed profile with an outer
wall, a rounded rim and an inner wall, revolved, so the cavity is open at the rim.

For physics, whose bodies collide as unions of convex pieces, `generate_object_parts` and
`load_convex_parts` cut each part along its own construction: horizontal bands of a revolved
profile (whole where they reach the axis, angular wedges of a wall elsewhere), runs of a tube's
segments, blocks of a slab's cells; convex parts stay whole. Bands, segments and cells merge, and
wedges widen, only while the union stays within `PIECE_TOLERANCE` (0.5 mm) of the solid, where
V-HACD's voxels thicken thin walls by millimetres.

Real-world parameter ranges sampled per category (metres; "U" = uniform, D = diameter):

=========  ===================================================================================
category   parameters
=========  ===================================================================================
book       height 0.15-0.30 (x), width 0.62-0.80 x height (y), thickness 0.015-0.05 (z);
           paperback (one rounded box) or hardcover (2-3 mm boards, 2-4 mm overhang, round spine)
bottle     height 0.18-0.33, body D 0.055-0.09, neck D 0.022-0.032, neck 0.02-0.09 long,
           shoulder round / conical / S-shaped, screw cap 12-22 mm or foil capsule 25-40 mm,
           optional waist
bowl       rim D 0.11-0.22, height 0.30-0.50 x D (0.04-0.10), wall 3-6 mm, optional foot ring
cap        crown 0.18-0.21 long, 0.82-0.92 x long wide, 0.085-0.115 high, wall 2-4 mm;
           brim 0.06-0.085 beyond the crown, 3-6 mm thick, drooping 0-15 mm; top button
cellphone  width 0.06-0.078 (y), length 1.9-2.2 x width (x), thickness 7-11 mm (z), plan corner
           radius 6-12 mm, optional camera bump 0.8-2 mm
cup        rim D 0.06-0.095, height 0.06-0.13; paper (wall 1.5-2.5 mm, bottom/rim D 0.62-0.80,
           rolled lip) or tumbler (wall 2.5-5 mm, bottom/rim D 0.75-0.97, base 5-15 mm)
hammer     length 0.25-0.36 (x), head 0.095-0.135 long (y); claw, ball-peen or mallet head
           (mallet D 0.04-0.06); oval handle 22-32 x 14-26 mm before its grip swell
mug        body D 0.07-0.095, height 0.08-0.115, wall 3-6 mm; D-shaped handle reaching
           22-40 mm from the body, oval tube 8-13 mm thick
scissors   length 0.13-0.25 (x), blades 0.5-0.6 x length, blade 1.5-2.5 mm thick; two finger rings
           (hole D 18-28 mm), handles 4-7 mm thick; opened 0-20 degrees
shampoo    height 0.14-0.25, width 0.055-0.09 (x), depth 0.40-0.65 x width, 0.03-0.055 (y);
           flip cap on top (D 24-40 mm) or "tottle" standing on a wide oval cap
=========  ===================================================================================

`families.EXTENT_RANGES` gives the resulting bounding-box extents per axis, which the tests check.

Every object has a part the Panda's 8 cm opening can close on: `graspable_width_ok` looks for
antipodal surface point pairs narrower than 7.5 cm (see there).

Six more procedural families beyond CAT10 widen the shape distribution (`novel_families`,
`NOVEL_CATEGORIES`: superquadric, csg, kettle, prism, bin, toy; their own table there), for the
novel-table dataset presets; `build_object_catalogue(categories=NOVEL_CATEGORIES)` lists them and
`load_mesh` / `load_convex_parts` load them like CAT10 objects.

The 11th category, "random", is a deterministic subset of `pybullet_data/random_urdfs` (1000
objects, each a set of 1-127 touching or overlapping convex parts in one .obj).
`load_random_urdf_mesh` applies the URDF's mesh scale, keeps each convex part as its own watertight
solid, rescales to a grasp-plausible size (largest extent 5-20 cm, smallest at most 7.5 cm) and
rejects objects that are not closed, have a piece floating apart from the rest, are degenerate
(thinner than 5 mm) or are not graspable.

Modules, bottom-up: `convex` (convex pieces of a construction), `primitives` (watertight parts
that carry their decomposition), `families` (the category generators), `novel_families` (the
six more), `graspability`, `random_urdfs`, `catalogue` (object specs, the split, loading meshes
and pieces). The names below are the package's public surface.
"""

from gdn_sim.objects.catalogue import (
    DEFAULT_CATALOGUE_SEED,
    DEFAULT_PER_CATEGORY,
    DEFAULT_TEST_FRACTION,
    ObjectSpec,
    build_object_catalogue,
    default_test_objects,
    load_convex_parts,
    load_mesh,
    split_train_test,
)
from gdn_sim.objects.families import (
    CATEGORIES,
    EXTENT_RANGES,
    PIECE_TOLERANCE,
    generate_object,
    generate_object_parts,
)
from gdn_sim.objects.graspability import GRASP_WIDTH_LIMIT, antipodal_widths, graspable_width_ok
from gdn_sim.objects.novel_families import (
    NOVEL_CATEGORIES,
    NOVEL_EXTENT_RANGES,
    generate_novel_object,
    generate_novel_object_parts,
)
from gdn_sim.objects.random_urdfs import (
    RANDOM_CATEGORY,
    load_random_urdf_mesh,
    random_urdf_objects,
    random_urdf_rejection,
    random_urdf_scale,
)

__all__ = [
    "CATEGORIES",
    "DEFAULT_CATALOGUE_SEED",
    "DEFAULT_PER_CATEGORY",
    "DEFAULT_TEST_FRACTION",
    "EXTENT_RANGES",
    "GRASP_WIDTH_LIMIT",
    "NOVEL_CATEGORIES",
    "NOVEL_EXTENT_RANGES",
    "PIECE_TOLERANCE",
    "RANDOM_CATEGORY",
    "ObjectSpec",
    "antipodal_widths",
    "build_object_catalogue",
    "default_test_objects",
    "generate_novel_object",
    "generate_novel_object_parts",
    "generate_object",
    "generate_object_parts",
    "graspable_width_ok",
    "load_convex_parts",
    "load_mesh",
    "load_random_urdf_mesh",
    "random_urdf_objects",
    "random_urdf_rejection",
    "random_urdf_scale",
    "split_train_test",
]
