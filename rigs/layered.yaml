# Three resculptors stacked on one skinned tube. `jiggle` follows the tube's axis with dynamics
# (secondary motion that lags and overshoots the sway), `ridge` raises a sculpted ridge on the
# side through three chained methods and is wrapped to its own input, so it rides on what the
# resculptors below it did. Swap `jiggle` and `ridge` and the result changes: order matters.
rigraph: 1
name: layered
fps: 24
frames: [1, 48]
view: {azimuth: 20, elevation: 10}
nodes:
  tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 3, rings: 64, segments: 32}}
  side:
    type: curve
    params:
      degree: 3
      points: [[0.1, 0.3, 0], [0.1, 0.42, 0.005], [0.1, 0.5, -0.005], [0.1, 0.58, 0.005], [0.1, 0.7, 0]]
  anim:
    type: pose
    inputs: {skeleton: tube.skeleton}
    params:
      interpolation: smooth
      keyframes:
        joint_1: {rotate: [[1, [0, 0, 0]], [10, [0, 0, 35]], [20, [0, 0, -30]], [30, [0, 0, 0]]]}
        joint_2: {rotate: [[1, [0, 0, 0]], [10, [0, 0, 30]], [20, [0, 0, -25]], [30, [0, 0, 0]]]}
stacks:
  body:
    mesh: tube.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}, params: {method: dual_quaternion}}
      - jiggle:
          type: resculptor
          inputs: {curve: tube.axis_curve}
          methods:
            - {type: curve_dynamics, params: {stiffness: 150, damping: 3, substeps: 4, start_frame: 1}}
          params:
            distance_metric: euclidean
            falloff_distance: 0.6
            volume_envelope: 0.0
            volume_distance: 0.2
      - ridge:
          type: resculptor
          inputs: {curve: side.out}
          methods:
            - {type: curve_relax, params: {iterations: 4, strength: 0.5}}
            - {type: curve_linearize, params: {amount: 0.5}}
            - type: curve_sculpt
              params:
                space: world
                offsets: {keys: [[1, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]],
                                 [24, [[0, 0, 0], [0.03, 0, 0], [0.05, 0, 0], [0.03, 0, 0], [0, 0, 0]]],
                                 [48, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]]],
                          interpolation: smooth}
          params:
            wrap_to: input
            falloff_distance: 0.15
            volume_distance: 0.12
outputs: {mesh: body.out}
