"""Cost plugins: OMPL optimization objectives over the needle state (entry points
``needle_ompl.costs``)."""
