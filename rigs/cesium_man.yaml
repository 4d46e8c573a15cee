# A real character: Cesium's CesiumMan (CC-BY 4.0, Cesium) walking, read from ../shared/models
# (not part of this repository; the demo skips this rig when the folder is absent). Dual
# quaternion skinning, then a resculptor down the front of the left thigh and over the knee,
# placed by picking four vertices: the thigh bulges as the knee bends (a pose-space offset driven
# by the knee's angle), and in arclength mode the skin slides over the knee.
rigraph: 1
name: cesium_man
fps: 24
frames: [1, 47]
view: {azimuth: -55, elevation: 5}
nodes:
  body: {type: gltf_mesh, params: {path: ../../shared/models/CesiumMan/glTF-Binary/CesiumMan.glb}}
  walk: {type: gltf_animation, params: {path: ../../shared/models/CesiumMan/glTF-Binary/CesiumMan.glb, clip: 0}}
  thigh: {type: curve_on_mesh, inputs: {mesh: body.mesh}, params: {vertices: [250, 2335, 201, 426], surface_path: true}}
stacks:
  walker:
    mesh: body.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: body.binding, pose: walk.pose}, params: {method: dual_quaternion}}
      - knee:
          type: resculptor
          inputs: {curve: thigh.out}
          methods:
            - {type: curve_relax, params: {iterations: 6, strength: 0.5, preserve_length: true}}
            - type: pose_space_offset
              name: bend
              inputs: {pose: walk.pose}
              params:
                drivers: [{joint: leg_joint_L_2, parent: leg_joint_L_1, mode: angle, axis: [0, 1, 0]}]
                frame_joint: leg_joint_L_1   # offsets along the thigh's front, in the joint's axes
                frame_axis: [0.76, 0.1, 0.65]
                examples:
                  - {name: straight, pose: [-0.416], offsets: [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]}
                  - name: bent
                    pose: [1.584]
                    offsets: [[0, 0, 0], [0, 0.01, 0], [0, 0.02, 0], [0, 0.03, 0], [0, 0.035, 0], [0, 0.035, 0], [0, 0.03, 0], [0, 0.02, 0], [0, 0.01, 0], [0, 0, 0]]
          params:
            parameterization: arclength
            falloff_distance: 0.12
            falloff_curvature: 3.0
            volume_distance: 0.06
            volume_envelope: 0.6
outputs: {mesh: walker.out}
