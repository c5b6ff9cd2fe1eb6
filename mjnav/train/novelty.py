"""Which maze cells each of a worker's episodes has entered on the current trip: the novelty bonus.

A trip runs from an episode's start, or from a respawn after reaching the goal, to the next of
either.  :class:`CellVisits` marks the steps that enter a cell for the first time on their trip;
with ``A3CConfig.novelty_bonus`` > 0 the learner adds that bonus to those steps' rewards in the
returns (never in the environment's reward, which the evaluation scores).  It is the simplest
count-based exploration bonus (a reward for a count of 0; Bellemare et al. 2016 and Strehl &
Littman 2008 reward 1/sqrt(count)), counted per trip so that the cells on the way to the goal pay
again after each respawn.  The cell is read from the simulator's position, as the loop-closure
labels are (Mirowski et al. 2017): a training signal only, never a network input.
"""

from __future__ import annotations

import numpy as np

from mjnav.agents.steering import cell_of


class CellVisits:
    """The cells entered on each of K episodes' current trips."""

    def __init__(self, positions):
        """Starts K trips at ``positions`` (K, 2), world (x, y) in metres."""
        self.visited = [{cell_of(xy)} for xy in positions]

    def restart(self, rows, positions) -> None:
        """Starts new trips for episodes ``rows`` at ``positions`` (one (x, y) per row)."""
        for k, xy in zip(rows, positions):
            self.visited[k] = {cell_of(xy)}

    def add(self, positions, respawned) -> np.ndarray:
        """Moves every episode to ``positions`` (K, 2) after a step; returns (K,) bools: whether
        the step entered a cell new to its trip.  Where ``respawned`` (K,) is set the step ended
        a trip: its position starts the next one and is not new."""
        novel = np.zeros(len(self.visited), bool)
        for k, xy in enumerate(positions):
            cell = cell_of(xy)
            if respawned[k]:
                self.visited[k] = {cell}
            elif cell not in self.visited[k]:
                self.visited[k].add(cell)
                novel[k] = True
        return novel
