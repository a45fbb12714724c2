format: needle-ompl/scene
version: 1
name: chest-ct-lung-biopsy
description: 'lung biopsy on slicerio''s CTChest4 (scenes/chest_ct.py): target right
  lung, 8 mm skin patch between ribs, chest wall 22.0 mm; reference arc kappa 0.0025
  /mm, 139.9 mm'
needle: {kappa_max: 0.02, diameter: 1.0, clearance: 1.0, max_length: 250.0}
insertion:
  position: [69.2846, 86.7682, -106.9167]
  tolerance: 0.5
  direction: [-0.037909, -0.937562, -0.345747]
  max_angle: 0.35
  radius: 8.0
target:
  position: [78.076, -48.8178, -136.9167]
  direction: [0.017293, -0.998654, -0.048898]
obstacles:
- type: segmentation
  image: chest_ct.seg.nrrd
  labels: [ribs, cervical vertebral column, thoracic vertebral column, lumbar vertebral
      column, vessels]
  representation: distance_field
tissue:
- labels: [tissue]
  mu_rot: 0.232
  mu_norot: 0.248
  f_c: 47.7
- labels: [right lung, left lung]
  mu_rot: 0.15
  mu_norot: 0.16
  f_c: 20.0
force_model: shear-double
bounds:
  low: [29.285, -88.818, -176.917]
  high: [118.076, 126.768, -66.917]
