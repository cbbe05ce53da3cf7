"""The limits of the suite, each named once: scene validation, the CLI's checks, the
benchmark parameters and the stages all read them from here."""

#: Samples per axis of the scalar field: the compact marching cubes packs a node's x, y, z in
#: 10 bits each.
MAX_SAMPLES = 1024
#: Space cells per axis.
MAX_CELLS = 1024
#: Width and height of a rendered frame, in pixels.
MAX_FRAME = 8192
#: The most particles a scene may hold (its lattice is made on the host, in float64, first).
MAX_PARTICLES = 1 << 25
#: The magnitude every value and derived constant of a scene stays within, so that the float32
#: shaders keep it finite and normal, with room for the products a pass forms (float32 spans
#: 1.2e-38 .. 3.4e38).
FLOAT32_SAFE = 1e30
#: Half floats' largest finite value, and their step relative to a value's magnitude (10
#: stored mantissa bits): what ``gpu.storage = "f16"`` can hold.
HALF_MAX = 65504.0
HALF_STEP = 2.0**-10
#: Sweep points one experiment run may have (each is at least one GPU setup; a sweep this
#: large is a typo in --set, or a job for shards).
MAX_POINTS = 20_000
