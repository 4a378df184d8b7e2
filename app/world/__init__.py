"""The world model: clouds, the demo scene and its depth camera, voxels, occluders, surfaces, obstacles."""
