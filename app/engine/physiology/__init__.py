"""Physiology: the virtual patient (left heart and circulation), the HeartMate 3, the Simaan 2009 known answer."""
