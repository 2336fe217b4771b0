"""Control layer: reference behaviour, input calculation, SISO and feedback-linearising MIMO laws."""
