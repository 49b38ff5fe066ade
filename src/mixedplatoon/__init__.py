"""mixedplatoon: cooperative longitudinal control of CAVs in mixed platoons (Shi et al.).

Layers, dependencies flowing downward only:
    cli -> experiments / report -> train / env / controllers -> metrics / topology
        -> physics / fuel -> data -> units
"""

__version__ = "0.1.0"
