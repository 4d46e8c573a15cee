# A rig that uses the third-party resculpt method curve_noise after a built-in one.
# Needs the package installed: `pip install -e examples/rigraph-noise-method` (make does it).
rigraph: 1
name: noise_example
frames: [1, 24]
nodes:
  tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 2}}
  side: {type: curve, params: {points: [[0.1, 0.2, 0], [0.1, 0.4, 0], [0.1, 0.6, 0], [0.1, 0.8, 0]]}}
stacks:
  body:
    mesh: tube.mesh
    deformers:
      - wobble:
          type: resculptor
          inputs: {curve: side.out}
          methods:
            - {type: curve_relax, params: {iterations: 4}}
            # relative: false keeps the noise at the bind pose too (by default a resculptor measures
            # every method against its own result on the bind curve, which would cancel it there)
            - {type: curve_noise, params: {amplitude: 0.02, frequency: 2.0, relative: false}}
          params: {falloff_distance: 0.25, volume_distance: 0.2}
outputs: {mesh: body.out}
