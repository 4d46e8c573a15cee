# An elbow bends to 100 degrees. Two resculptors layer over the linear blend skinning: a bicep that
# bulges with the bend (a pose-space offset sculpted at the full bend, plus volume compensation),
# and skin sliding over the elbow: a curve along the outside of the elbow in arclength mode, so
# the skin the bend stretches slides back toward its bind-time spacing.
rigraph: 1
name: arm
fps: 24
frames: [1, 36]
view: {azimuth: 0, elevation: 0}
nodes:
  limb: {type: arm_character}
  anim:
    type: pose
    inputs: {skeleton: limb.skeleton}
    params:
      interpolation: smooth
      keyframes:
        elbow: {rotate: [[1, [0, 0, 0]], [18, [0, 0, 100]], [36, [0, 0, 0]]]}
stacks:
  body:
    mesh: limb.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: limb.binding, pose: anim.pose}, params: {method: linear}}
      - bicep:
          type: resculptor
          inputs: {curve: limb.bicep_curve}
          methods:
            - type: pose_space_offset
              name: flex
              inputs: {pose: anim.pose}
              params:
                drivers: [{joint: elbow, parent: shoulder, mode: angle, axis: [0, 0, 1]}]
                frame_joint: shoulder
                frame_axis: [0, 1, 0]
                examples:
                  - name: full bend
                    pose: [1.745]
                    offsets: [[0, 0, 0], [0, 0.02, 0], [0, 0.035, 0], [0, 0.025, 0], [0, 0, 0]]
          params:
            falloff_distance: 0.14
            falloff_curvature: 1.8
            volume_distance: 0.1
            volume_width: 0.5
      - slide:
          type: resculptor
          inputs: {curve: limb.elbow_curve}
          params:
            parameterization: arclength
            falloff_distance: 0.12
            falloff_curvature: 1.8
            volume_envelope: 0.0
            volume_distance: 0.1
outputs: {mesh: body.out}
