"""Real anatomy: segmentations by name, their cropped and cached collision fields, tissue."""
