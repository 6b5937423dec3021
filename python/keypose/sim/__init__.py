"""robosuite simulation: scripted demonstrations with ground truth, and rendering (docs/demos.md).

Modules (imported on demand; robosuite is imported only when an environment is made):

- ``env``: environments with absolute world-frame OSC, ``env_args``, observations, states;
- ``expert``: the scripted Can and Square experts; ``modes``: Square's insertion modes;
- ``scene``: poses and contacts; ``groundtruth``: event frames from contacts and commands;
- ``episode``: recording one attempt; ``generate``: N demos in parallel; ``writer``: the HDF5 file;
- ``render``: frames re-rendered from saved states; ``accuracy``: labeller against ground truth;
- ``synthetic``: synthetic demos with known events, made without a simulator (numpy only).
"""
