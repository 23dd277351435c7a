"""The physics core that the plant and the controllers share: the tyre (eq. 2, 38), the one slip
function (eq. 1), the brake actuator and hydraulic modulator models, the KPIs (eq. 35-37) and
the compiling decorator. Pure functions and plain data: no bus, no files, no clocks."""
