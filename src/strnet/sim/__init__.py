"""Simulator: MiniWorld scenes, the robot, collision, the expert planner and data generation.

Modules: `geometry` (pure 2-D geometry), `layout` (scene description), `scenes` (seeded scene
families and their registry), `collision` (footprints, contact onsets, stuck detection), `robot`
(unicycle), `planner` (occupancy grid, cost-to-go, smoothing), `expert` (pure pursuit, noisy expert),
`routes` (start/goal routes, topological-map nodes), `render` (MiniWorld headless rendering), `env`
(`NavSim`), `topdown` (map images), `seeds` (data vs evaluation seed ranges), `datagen` (GNM datasets),
`topomap` (topological maps on disk), `commands` (`strnet sim ...`). MiniWorld is imported only
when something is rendered.
"""
