"""The field trial: two policies interleaved by task on the live cell, a sequential test of the
difference of their mean execution time per task, and the cell going on with the winner
(``hrc-cell run --trial A,B``). ``schedule.py``: the arm of each task; ``sequential.py``: the
always-valid confidence sequence and the verdict; ``live.py``: the trial on the controller;
``settings.py``: the station's ``[trial]`` table; ``report.py``: ``hrc-cell trial report``;
``sim.py``: simulated trials on the simulated cell (bench/field_trial.py)."""
