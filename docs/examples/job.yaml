# A generation job (GenerationSpec): `dexfactory jobs submit docs/examples/job.yaml --wait` on a server,
# `dexfactory demo --spec docs/examples/job.yaml` here. Every field is optional: one left out takes its default
# (shown in openapi/openapi.json); an invalid one is named, with its allowed range, before anything is sent.
num_trajectories: 16          # accepted demonstrations wanted
shard_size: 4                 # trajectory slots per shard (the unit a worker runs)
seed: 7                       # every slot's seeds derive from it: same spec, same dataset
policy: reference             # "reference" (zero residual), a residual policy id, or "auto"
max_attempts_per_trajectory: 8
keep_rejected: false          # true: failed attempts go to <dataset id>-rejected
dataset:
  id: example-grasps          # lower-case letters, digits, '_' and '-'
  append: false               # true: add to an existing dataset of this id

# p(z): the approach the reference skill starts from (each a constant, uniform, normal or choice)
skill_distribution:
  elevation_deg: {kind: uniform, low: 70, high: 90}
  azimuth_deg: {kind: uniform, low: -180, high: 180}
  standoff_m: {kind: constant, value: 0.12}

# p(φ): the superquadric's semi-axes (metres, 0.005 to 1) and exponents (0 < ε ≤ 2)
object_distribution:
  a1: {kind: uniform, low: 0.02, high: 0.05}
  a2: {kind: uniform, low: 0.02, high: 0.05}
  a3: {kind: uniform, low: 0.05, high: 0.10}
  eps1: {kind: uniform, low: 0.2, high: 1.0}
  eps2: {kind: uniform, low: 0.2, high: 1.8}

scene:
  hand: shadow_hand           # or shadow_lite
  object_density_kg_m3: {kind: uniform, low: 300, high: 1000}   # kg/m³: packaged goods, a cereal box to a can

render:
  width: 96                   # even (H.264)
  height: 96
  cameras: [left]

randomization:
  object_yaw_deg: {kind: uniform, low: -180, high: 180}
  standing_prob: 0.2          # share of objects standing rather than lying
  object_colour: true
  object_texture: true
  table_colour: true
  light_intensity_scale: {kind: uniform, low: 0.6, high: 1.2}

task: Grasp the object on the table and lift it.
