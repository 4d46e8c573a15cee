# The talk's Figure 1: a head nods and turns on its neck. Linear blend skinning collapses the front
# of the neck; a resculptor along it restores the bulge, with a pose-space offset sculpted at the
# full nod and volume compensation for the compression the skinning makes.
rigraph: 1
name: neck
fps: 24
frames: [1, 48]
view: {azimuth: 70, elevation: 5}
nodes:
  bust: {type: head_character}
  anim:
    type: pose
    inputs: {skeleton: bust.skeleton}
    params:
      interpolation: smooth
      keyframes:
        neck_0: {rotate: [[1, [0, 0, 0]], [14, [14, 0, 0]], [26, [0, 0, 0]], [38, [6, 20, 0]], [48, [0, 0, 0]]]}
        neck_1: {rotate: [[1, [0, 0, 0]], [14, [16, 0, 0]], [26, [0, 0, 0]], [38, [6, 20, 0]], [48, [0, 0, 0]]]}
        head:   {rotate: [[1, [0, 0, 0]], [14, [20, 0, 0]], [26, [0, 0, 0]], [38, [6, 15, 0]], [48, [0, 0, 0]]]}
stacks:
  body:
    mesh: bust.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: bust.binding, pose: anim.pose}, params: {method: linear}}
      - bulge:
          type: resculptor
          inputs: {curve: bust.front_curve}
          methods:
            - type: pose_space_offset
              name: nod
              inputs: {pose: anim.pose}
              params:
                drivers: [{joint: head, parent: torso, mode: angle, axis: [1, 0, 0]}]
                frame_joint: torso
                frame_axis: [0, 0, 1]
                examples:
                  - name: full nod
                    pose: [0.873]
                    offsets: [[0, 0, 0], [0, 0.017, 0], [0, 0.028, 0], [0, 0.021, 0], [0, 0, 0]]
          params:
            falloff_distance: 0.12
            falloff_curvature: 3.0
            volume_distance: 0.14
            volume_width: 0.45
            volume_envelope: 1.0
outputs: {mesh: body.out, bulge_curve: bulge.resculpted_curve}
