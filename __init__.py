"""covblur extension entry point: Blender calls register()/unregister() here."""


def register():
    from . import covblur_addon
    covblur_addon.register()


def unregister():
    from . import covblur_addon
    covblur_addon.unregister()
