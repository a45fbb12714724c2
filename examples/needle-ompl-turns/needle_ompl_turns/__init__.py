"""An example needle-ompl plugin: the ``turns`` cost and the ``tunnel`` scene generator."""
