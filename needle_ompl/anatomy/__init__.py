"""Real anatomy: segmentations by name, their cropped and cached collision fields, tissue, and
points placed on the images in 3D Slicer (:mod:`.markups_points`)."""
