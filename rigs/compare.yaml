# The resculptor's peers side by side (../shared/design/PEERS.md, README "The resculptor's peers"):
# one arm, its elbow bent to 100 degrees at frame 18, under linear blend (LBS), dual quaternion
# and offset curve skinning, and under a wire, a lattice, delta mush and a resculptor, each of
# these four layered over LBS. The wire and the resculptor get the same curve along the top of
# the upper arm and the same sculpt, lifting it into a bicep as the elbow bends; the lattice
# lifts the same region. Each stack is one panel of `make demo`'s out/compare.png.
rigraph: 1
name: compare
fps: 24
frames: [1, 36]
view: {azimuth: 20, elevation: 10}
nodes:
  arm: {type: arm_character}
  anim:
    type: pose
    inputs: {skeleton: arm.skeleton}
    params:
      interpolation: smooth
      keyframes:
        elbow: {rotate: [[1, [0, 0, 0]], [18, [0, 0, 100]], [36, [0, 0, 0]]]}
  lifted:                                  # the wire curve: the bicep curve, sculpted
    type: curve_sculpt
    inputs: {curve: arm.bicep_curve}
    params:
      offsets: &bicep
        interpolation: smooth
        keys:
          - [1, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]]
          - [18, [[0, 0, 0], [0, 0.02, 0], [0, 0.035, 0], [0, 0.025, 0], [0, 0, 0]]]
          - [36, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]]
stacks:
  linear:
    mesh: arm.mesh
    deformers:
      - lbs: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: linear}}
  dual_quaternion:
    mesh: arm.mesh
    deformers:
      - dqs: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: dual_quaternion}}
  offset_curve:
    mesh: arm.mesh
    deformers:
      - ocs: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: offset_curve}}
  wire:
    mesh: arm.mesh
    deformers:
      - wire_skin: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: linear}}
      - bicep_wire:
          type: wire
          inputs: {curve: lifted.out, base: arm.bicep_curve}
          params: {dropoff_distance: 0.14}
  lattice:
    mesh: arm.mesh
    deformers:
      - lattice_skin: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: linear}}
      - bicep_lattice:
          type: lattice
          params:
            divisions: [4, 2, 2]                 # 5 x 3 x 3 control points around the upper arm
            origin: [0.0, -0.1, -0.1]
            axes: [[0.33, 0, 0], [0, 0.2, 0], [0, 0, 0.2]]
            offsets: [                           # i (along the arm) fastest, then j (up), then k
              [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
              [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
              [0, 0, 0], [0, 0.018, 0], [0, 0.03, 0], [0, 0.021, 0], [0, 0, 0],
              [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
              [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
              [0, 0, 0], [0, 0.036, 0], [0, 0.06, 0], [0, 0.042, 0], [0, 0, 0],
              [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
              [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
              [0, 0, 0], [0, 0.018, 0], [0, 0.03, 0], [0, 0.021, 0], [0, 0, 0]]
            envelope: {keys: [[1, 0], [18, 1], [36, 0]], interpolation: smooth}
  delta_mush:
    mesh: arm.mesh
    deformers:
      - mush_skin: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: linear}}
      - mush: {type: delta_mush, params: {iterations: 10, step: 0.5}}
  resculptor:
    mesh: arm.mesh
    deformers:
      - resculpt_skin: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: linear}}
      - bicep:
          type: resculptor
          inputs: {curve: arm.bicep_curve}
          methods: [{type: curve_sculpt, params: {offsets: *bicep}}]
          params: {falloff_distance: 0.14, falloff_curvature: 1.8, volume_distance: 0.1, volume_width: 0.5}
