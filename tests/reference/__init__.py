"""Reference implementations used only as test oracles (vectorised numpy or plain loops)."""
