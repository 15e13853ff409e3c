"""The arm and passive-muscle model of the paper (eqs. 1-16), patient profiles, postures."""
