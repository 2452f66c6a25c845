"""``dlnet fleet``: many videos as Ray tasks, each running the function ``dlnet reconstruct`` runs (inputs and
naming: :mod:`.inputs`; Ray: :mod:`.engine`; resume and reports: :mod:`.report`; overview: :mod:`.overview`;
the whole run: :mod:`.run`)."""
