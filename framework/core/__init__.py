"""The core: errors, the case schema, the scene, the force-term contract, hooks and the plugin registry."""
