"""The world the agent lives in, below everything that acts in it: text mazes (:mod:`.maze`),
the paper's map set (:mod:`.maps`), the geometry in metres (:mod:`.geometry`), wall textures
(:mod:`.textures`), the maze-to-MJCF compiler (:mod:`.mjcf`) and the offscreen renderer
(:mod:`.render`).  Nothing here knows about tasks, agents or training.
"""
