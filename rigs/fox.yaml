# A real character: the glTF sample Fox (mesh CC0 by PixelMannen, rig and animation CC-BY 4.0 by
# tomkranis, read from ../shared/models; not part of this repository, and the demo skips this rig
# when the folder is absent), running. Every triangle of the Fox is its own piece in the file:
# the resculptors' geodesic falloff walks the welded surface, so no seam opens. Dual quaternion
# skinning, then two resculptors: the tail follows its skinned curve with dynamics (it lags and
# overshoots the run's swing), and the throat, placed by picking three vertices, keeps its volume
# as the neck bends (volume compensation).
rigraph: 1
name: fox
fps: 24
frames: [0, 27]
view: {azimuth: -70, elevation: 8}
nodes:
  body: {type: gltf_mesh, params: {path: ../../shared/models/Fox/glTF-Binary/Fox.glb}}
  run: {type: gltf_animation, params: {path: ../../shared/models/Fox/glTF-Binary/Fox.glb, clip: Run}}
  tail_line: {type: curve_on_mesh, inputs: {mesh: body.mesh}, params: {vertices: [525, 60, 122], surface_path: true}}
  throat_line: {type: curve_on_mesh, inputs: {mesh: body.mesh}, params: {vertices: [72, 137, 30], surface_path: true}}
stacks:
  runner:
    mesh: body.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: body.binding, pose: run.pose}, params: {method: dual_quaternion}}
      - tail:
          type: resculptor
          inputs: {curve: tail_line.out}
          methods:
            - {type: curve_dynamics, params: {stiffness: 40, damping: 3, substeps: 4, start_frame: 0}}
          params: {falloff_distance: 22, falloff_curvature: 3.0, volume_envelope: 0.0}
      - throat:
          type: resculptor
          inputs: {curve: throat_line.out}
          params: {parameterization: arclength, falloff_distance: 12, volume_distance: 12, volume_width: 0.4, volume_envelope: 2.0}
outputs: {mesh: runner.out}
