"""SB3 algorithm classes (subclasses of SB3's SAC)."""
