format: needle-ompl/scene
version: 1
name: lung-phantom-1
description: procedural left-lung phantom, seed 1 (scenes/lung_phantom.py)
needle: {kappa_max: 0.02, diameter: 1.0, clearance: 1.0, max_length: 250.0}
insertion:
  position: [-122.5671, -70.7066, 62.5]
  tolerance: 0.5
target:
  position: [-85.4833, -35.7575, 69.9908]
  direction: [0.61103, 0.791008, 0.030813]
obstacles:
- type: segmentation
  image: lung_phantom.nii.gz
  labels: [rib, airway, artery, vein, mediastinum]
  label_names: lung_phantom_labels.json
  representation: distance_field
tissue:
- labels: [body_wall]
  mu_rot: 0.232
  mu_norot: 0.248
  f_c: 47.7
- labels: [lung]
  mu_rot: 0.15
  mu_norot: 0.16
  f_c: 20.0
- labels: [tumour]
  mu_rot: 0.3
  mu_norot: 0.32
  f_c: 80.0
force_model: shear-double
bounds:
  low: [-162.567, -110.707, 22.5]
  high: [-45.483, 4.243, 109.991]
