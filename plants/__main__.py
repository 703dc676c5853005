"""`python -m plants`: regenerate plants/models/*.xml."""
from plants import write_models

for p in write_models():
    print(p)
