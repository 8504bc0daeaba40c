"""The lab's files: what a phantom holds (:mod:`~jaxpalp.lab.phantom_map`) and which sweeps
a calibration takes on it (:mod:`~jaxpalp.lab.calibration_plan`, the plan file and its
schema; :mod:`~jaxpalp.lab.calibration_design`, the design turned into sweeps).

Above the simulator (a map builds the simulated phantom it describes), below the
evaluation studies and the command line.
"""
