"""What a loss may say and to which networks: kinds and symbolic shapes, the typed primitive
set (DEAP), the network contract of a compiled loss, the language registry and the SymPy
vocabulary for reading losses (paper App. A.1; docs/design.md "The search language")."""
