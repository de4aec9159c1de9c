"""What the scan missed: unseen space next to the workpiece, surface seen by one view or only at
grazing angles (:func:`cadless.gaps.analyse.analyse_gaps`, ``gaps.json``)."""
