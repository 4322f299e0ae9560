"""The pure control core: tasks, the saturated projected-gradient law, obstacles, rigidity.

Nothing here does I/O, keeps a clock or logs; the simulator and the agents call the same code.
"""
