"""The floating hand: one interface (``base.Hand``), the hands behind it by name (``hands``:
the Robotiq 3F of ``robotiq``, ``model`` and ``controller``; the parallel jaw of
``parallel_jaw``), and one grasp trial for any of them (``trial``, ``protocol``, ``version``)."""
