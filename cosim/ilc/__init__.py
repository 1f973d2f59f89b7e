"""ILC algorithms on arrays: lifted model, identification, laws, observer, gain design.

Nothing here imports fmpy; a plant is anything with the ``trial`` method of
:class:`smcilc.cosim.ilc.identify.TrialPlant`.
"""
