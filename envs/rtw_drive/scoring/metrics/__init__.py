"""The sub-score metrics of the batched scorer: one concern per module, pure functions of arrays.

NC (:mod:`~rtw_drive.scoring.metrics.collision`), DAC (``drivable``), DDC (``direction``), TLC
(``traffic_light``), EP (``progress``), TTC (``ttc``), C and HC (``comfort``), EC (``extended_comfort``),
LK (``lane_keeping``), PDMS / EPDMS and the human filter (``aggregate``), open-loop L2 and collision
(``open_loop``) and the endpoint distance d_E (``endpoint``).
"""
