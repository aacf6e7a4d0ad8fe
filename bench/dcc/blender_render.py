"""Run inside Blender's Python (the ``bpy`` wheel): import a baked stage with Blender's own USD
importer, render it with Cycles from the stage camera, write the linear float EXR and a JSON of
what the importer built (per mesh: material, its image texture, colour space, UV map).

    python3 blender_render.py STAGE.usda OUT.exr OUT.json WIDTH HEIGHT SAMPLES [PURPOSE]

Only emission is rendered: no lights are imported, the world is black, meshes are visible to
camera rays only, Cycles stops at the camera hit (max bounces 0) and samples the pixel centre
(filter width 0.01 px), so a pixel is the emission of the surface seen through its centre: the
lightmap's texture value.
"""

import json
import sys

import bpy

stage, out_exr, out_json, width, height, samples = sys.argv[1:7]
purpose = sys.argv[7] if len(sys.argv) > 7 else "MTL_FULL"

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=stage, import_lights=False, mtl_purpose=purpose)
scene = bpy.context.scene
cameras = [o for o in scene.objects if o.type == "CAMERA"]
scene.camera = cameras[0]
scene.camera.data.sensor_fit = "HORIZONTAL"

world = bpy.data.worlds.new("black")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
scene.world = world

# The lightmap materials emit; Cycles would also light each surface by the others' emission
# through the Principled BSDF's dielectric specular layer (next-event estimation even at max
# bounces 0). Only camera rays may see the meshes, and emission is not sampled as light.
for obj in scene.objects:
    if obj.type == "MESH":
        for attr in ("visible_diffuse", "visible_glossy", "visible_transmission",
                     "visible_volume_scatter", "visible_shadow"):
            setattr(obj, attr, False)
for mat in bpy.data.materials:
    mat.cycles.emission_sampling = "NONE"

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = int(samples)
scene.cycles.use_denoising = False
scene.cycles.max_bounces = 0
scene.cycles.filter_width = 0.01
scene.cycles.seed = 0
scene.render.resolution_x = int(width)
scene.render.resolution_y = int(height)
scene.render.resolution_percentage = 100
scene.view_settings.view_transform = "Standard"
scene.view_settings.look = "None"
scene.view_settings.exposure = 0.0
scene.view_settings.gamma = 1.0
scene.render.image_settings.file_format = "OPEN_EXR"
scene.render.image_settings.color_depth = "32"
scene.render.image_settings.color_mode = "RGB"
scene.render.filepath = out_exr
bpy.ops.render.render(write_still=True)

meshes = {}
for obj in scene.objects:
    if obj.type != "MESH":
        continue
    info = {"uv_maps": [uv.name for uv in obj.data.uv_layers], "materials": []}
    for slot in obj.material_slots:
        mat = slot.material
        entry = {"name": mat.name if mat else None}
        if mat and mat.use_nodes:
            for node in mat.node_tree.nodes:
                if node.type == "TEX_IMAGE" and node.image:
                    entry["image"] = bpy.path.abspath(node.image.filepath)
                    entry["colorspace"] = node.image.colorspace_settings.name
                if node.type == "UVMAP":
                    entry["uv_map"] = node.uv_map
        info["materials"].append(entry)
    meshes[obj.name] = info
camera = scene.camera.data
with open(out_json, "w") as f:
    json.dump({"blender": bpy.app.version_string, "camera": scene.camera.name,
               "lens_mm": camera.lens, "sensor_mm": [camera.sensor_width, camera.sensor_height],
               "clip": [camera.clip_start, camera.clip_end],
               "camera_location": list(scene.camera.matrix_world.translation),
               "meshes": meshes}, f, indent=1)
