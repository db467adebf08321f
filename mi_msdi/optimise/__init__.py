"""MSDI: motion optimisation under the prior's score and the scene's constraints (``msdi.py``, ``losses.py``), the foot-lock pass (``footlock.py``) and the ``generate`` job (``generate.py``)."""
