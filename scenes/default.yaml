# The shipped default scene: a 118 mm deep target behind a field of spheres (units mm).
format: needle-ompl/scene
version: 1
name: default
needle: {kappa_max: 0.02, diameter: 1.0, clearance: 1.0, max_length: 200.0}
insertion: {position: [0.0, 0.0, 0.0], tolerance: 0.5}
target: {position: [12.0, -6.0, 118.0], direction: [0.25, -0.05, 1.0]}
force_model: shear-double
bounds: {low: [-60.0, -60.0, -10.0], high: [60.0, 60.0, 140.0]}
obstacles:
  - {type: sphere, center: [3.0, -1.0, 45.0], radius: 6.0}
  - {type: sphere, center: [14.0, 4.0, 70.0], radius: 5.0}
  - {type: sphere, center: [-8.0, -10.0, 80.0], radius: 7.0}
  - {type: sphere, center: [6.0, -14.0, 95.0], radius: 4.0}
  - {type: sphere, center: [18.0, -4.0, 100.0], radius: 3.5}
  - {type: sphere, center: [-4.0, 8.0, 30.0], radius: 5.0}
  - {type: sphere, center: [10.0, 12.0, 105.0], radius: 6.0}
  - {type: sphere, center: [-12.0, 2.0, 55.0], radius: 4.5}
