# The experiment grid (docs/method.md, "The experiment grid"). Coordinates are in the datasets' local metric frame.

simulate:  # the default data: digital-twin recordings on the shipped maps (maps/, BSD-3-Clause)
  recordings:
    - {dataset: rounD, recording_id: 0, location_id: 1, map: maps/DEU_Kackertstrasse-1.xml, duration: 780, seed: 0}
    - {dataset: inD, recording_id: 1, location_id: 4, map: maps/DEU_AachenAseag-1.xml, duration: 600, seed: 1}
    - {dataset: inD, recording_id: 22, location_id: 2, map: maps/DEU_AachenFrankenburg-1.xml, duration: 900, seed: 22}
    - {dataset: inD, recording_id: 7, location_id: 1, map: maps/DEU_AachenBendplatz-1.xml, duration: 1500, seed: 7}
    # held out of the sets (experiments.<name>.held_out): measured on, and replayed in the closed loop
    - {dataset: inD, recording_id: 23, location_id: 2, map: maps/DEU_AachenFrankenburg-1.xml, duration: 900, seed: 23}
    - {dataset: rounD, recording_id: 1, location_id: 1, map: maps/DEU_Kackertstrasse-1.xml, duration: 780, seed: 1}

ingest:
  # A folder holding inD/ and rounD/ subfolders of NN_tracks.csv, NN_tracksMeta.csv,
  # NN_recordingMeta.csv triplets. Point it at real data, e.g. /data/levelx, to use that instead.
  raw_dir: data/raw

select:
  rate: 2           # downsampling: 25 Hz -> dt = 0.08 s
  min_travel: 10.0  # m; a vehicle that never gets this far from its start is parked

# The interaction labels (stage `context`, docs/interaction.md). Each key overrides the default of
# the field of that name of ContextRules (natproj_core/data/context.py), which says what it means:
# queue_gap, headway, path_half_width, lane_half_width, same_way, crossing_ahead, crossing_reach,
# walking, critical_gap, conflict_ahead, conflict_clearance, plan_lag, step.
context: {}

experiments:
  curved_road:  # Exp. 1: inD location 4, vehicles starting and ending in one lane
    dataset: inD
    recordings: [1]
    map: maps/DEU_AachenAseag-1.xml
    start_set: {circle: {center: [55.1, -113.6], radius: 4.0}}
    end_set: {circle: {center: [241.6, -31.2], radius: 4.0}}
  intersection:  # Exp. 2: inD location 2, eastbound through the junction and the crosswalk
    dataset: inD
    recordings: [22]
    held_out: [23]  # never in its sets: its humans measure them, its road users meet the closed loop
    map: maps/DEU_AachenFrankenburg-1.xml
    start_set: {circle: {center: [-5.0, -44.2], radius: 4.0}}
    end_set: {circle: {center: [157.9, -13.4], radius: 4.0}}
  stop_sign:  # inD location 1: from the north-west arm over the stop line of lanelet 5 to the east arm
    dataset: inD
    recordings: [7]
    map: maps/DEU_AachenBendplatz-1.xml
    start_set: {circle: {center: [-0.7, 26.0], radius: 4.0}}
    end_set: {circle: {center: [88.5, 1.0], radius: 4.0}}
  roundabout:  # Exp. 3: rounD location 1, entering from the north arm, any exit
    dataset: rounD
    recordings: [0]
    held_out: [1]
    map: maps/DEU_Kackertstrasse-1.xml
    start_set: {circle: {center: [99.3, -0.3], radius: 4.0}}
    end_set: null

natset:
  seed: 0           # random state of the clustering at every step
  min_width: 0.1    # m; thinner clusters (stopped or lined-up cars) become rectangles this wide
  coverage_methods: [unimodal]  # built again per recording left out (stage coverage), where an experiment has them
  methods:  # per experiment: name -> clustering strategy and its options
    curved_road:
      unimodal: {strategy: unimodal}
      kmeans2: {strategy: kmeans, k: 2}
    intersection:
      unimodal: {strategy: unimodal}
      kmeans3: {strategy: kmeans, k: 3}
    stop_sign:
      unimodal: {strategy: unimodal}
      kmeans3: {strategy: kmeans, k: 3}
    roundabout:
      unimodal: {strategy: unimodal}
      kmeans5: {strategy: kmeans, k: 5}
      kmeans7: {strategy: kmeans, k: 7}
      hdbscan: {strategy: hdbscan, min_cluster_size: 3, cluster_selection_epsilon: 1.0}

project:
  formulation: scip     # scip (SCIP hosting the engine), engine (its own search) or paper (CVXPY + SCIP, the baseline)
  time_limit: 120.0     # s per projection: room for the 3-means stop-sign cell with rules, the longest, on a busy machine
  gap: 1.0e-4           # relative optimality gap
  gamma: 0.1            # control effort weight
  mass: 1.0
  dt: 0.08              # s; must match select.rate at 25 Hz
  steps: 150            # Ta of every reference (project.grid.<experiment>.steps overrides it)
  rules: [none, road]   # every cell without rules (the paper's problem) and with the map's speed limits (docs/rules.md)
  grid:  # per experiment: frame skips and references (each starts at the data's mean initial state)
    curved_road:
      frame_skips: [1]
      references:
        straight: {kind: straight}   # constant velocity from the data's mean initial state
    intersection:
      frame_skips: [1]
      references:
        straight: {kind: straight}
    stop_sign:
      frame_skips: [1]
      steps: 240       # the humans reach the line after 13 s or more: a longer horizon than the others
      references:  # through the junction at 8 m/s, without stopping at the line
        through: {kind: polyline, speed: 8.0, waypoints: [[29.3, -7.2], [49.6, -28.9], [66.5, -21.6], [80.4, -7.0]]}
    roundabout:
      frame_skips: [1, 2, 4, 8]
      references:  # hand-designed, from the north arm; named by where they leave the picture
        left: {kind: polyline, speed: 8.0, waypoints: [[108, -50], [104, -63], [95, -69], [65, -66]]}
        down: {kind: polyline, speed: 8.0, waypoints: [[108, -50], [106, -66], [112, -80], [118, -100], [128, -138]]}
        right: {kind: polyline, speed: 8.0, waypoints: [[108, -50], [106, -66], [116, -80], [125, -75], [140, -73], [168, -67]]}

logs:
  enabled: true     # every stage writes logs/<stage>/<stage>-<key>.rrd and .mcap
  maps:             # the lanelet map of each dataset location, drawn under the logged tracks
    inD: {1: maps/DEU_AachenBendplatz-1.xml, 2: maps/DEU_AachenFrankenburg-1.xml, 3: maps/DEU_AachenHeckstrasse-1.xml, 4: maps/DEU_AachenAseag-1.xml}
    rounD: {0: maps/DEU_Neuweiler-1.xml, 1: maps/DEU_Kackertstrasse-1.xml, 2: maps/DEU_Thiergarten-1.xml}

closed_loop:  # stage closed_loop: the online Projector in a planning loop (README, "Online projection for planners")
  experiment: roundabout
  method: kmeans7
  frame_skip: 1
  references: [left, down, right]
  rate: 10.0          # Hz: planning calls per second, each with a deadline of one cycle
  horizon: 30         # steps planned ahead at every call (2.4 s)
  disturbance: 0.2    # m/s^2: std of the seeded acceleration disturbance, per axis and step
  seed: 0
  compare_cold: false # also drive each loop with warm starts off
  also:  # more loops, with the settings above unless they say otherwise (steps: their experiment's)
    - {experiment: stop_sign, method: unimodal, references: [through], rules: road}  # the plans keep the stop line
    - {experiment: stop_sign, method: kmeans3, references: [through], rules: road}
    # held-out humans replaced, among their recordings' road users (docs/interaction.md)
    - {experiment: intersection, method: unimodal, references: [straight], encounters: 3}
    - {experiment: roundabout, method: kmeans7, references: [down], encounters: 2}
