"""Ultrasound elastography: strain images to modulus maps and the planner's tissue parameters.

- :mod:`elastography.images`: strain images and B-mode stacks with their pixel spacing (NumPy, CSV, DICOM).
- :mod:`elastography.inverse`: the paper's iterative plane-stress inverse FE (section II-B).
- :mod:`elastography.segment`: skin, gel and target from the map, refined by a parametric fit.
- :mod:`elastography.pipeline`: image -> ``PhantomEstimate`` and the Fig. 6 figure.
- :mod:`elastography.rf`: RF frames -> displacement (coarse-to-fine NCC) -> least-squares strain.
- :mod:`elastography.tracking`: target tracking in B-mode sequences by DIC (section II-D).
- :mod:`elastography.forward`: the 2D forward model that makes synthetic strain images.
"""
