"""Point display: a vertex-only mesh shown as points through a geometry-nodes modifier,
coloured by its ``Col`` attribute in Material Preview, Rendered, EEVEE and Cycles.

Workbench (Solid) draws these points in the material's viewport colour: it does not read
colour attributes of point clouds.
"""

from __future__ import annotations

import bpy
import numpy as np

GROUP_NAME = "HPS_point_display"


def point_display_group():
    """The shared node group: mesh vertices to points of the modifier's radius, with the
    object's material."""
    tree = bpy.data.node_groups.get(GROUP_NAME)
    if tree is not None:
        return tree
    tree = bpy.data.node_groups.new(GROUP_NAME, "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    radius = tree.interface.new_socket("Radius", in_out="INPUT", socket_type="NodeSocketFloat")
    radius.default_value, radius.min_value = 0.006, 0.0
    tree.interface.new_socket("Material", in_out="INPUT", socket_type="NodeSocketMaterial")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = tree.nodes, tree.links
    group_in, group_out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    to_points = nodes.new("GeometryNodeMeshToPoints")
    set_material = nodes.new("GeometryNodeSetMaterial")
    links.new(group_in.outputs["Geometry"], to_points.inputs["Mesh"])
    links.new(group_in.outputs["Radius"], to_points.inputs["Radius"])
    links.new(to_points.outputs["Points"], set_material.inputs["Geometry"])
    links.new(group_in.outputs["Material"], set_material.inputs["Material"])
    links.new(set_material.outputs["Geometry"], group_out.inputs["Geometry"])
    group_in.location, to_points.location, set_material.location, group_out.location = (
        (-400, 0),
        (-200, 0),
        (0, 0),
        (200, 0),
    )
    return tree


def attribute_material(name: str, fallback_rgb=(0.7, 0.7, 0.7)):
    """A material whose base colour is the ``Col`` attribute (viewport colour: ``fallback_rgb``)."""
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender 4.x; 5.0 gives every new material its nodes
        mat.use_nodes = True
    mat.diffuse_color = (*fallback_rgb, 1.0)
    nt = mat.node_tree
    bsdf = nt.nodes.get("Principled BSDF")
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_name = "Col"
    attr.location = (-300, 200)
    nt.links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def add_point_cloud(
    name: str,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    radius: float = 0.006,
    collection=None,
    material=None,
):
    """An object showing (N, 3) ``points`` as spheres of ``radius`` metres, with optional
    (N, 3) or (N, 4) ``colors`` in [0, 1] (the ``Col`` point attribute). Built in bulk."""
    points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(points))
    # The position attribute directly: several times faster than MeshVertex.co.
    mesh.attributes["position"].data.foreach_set("vector", points.ravel())
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float32).reshape(len(points), -1)
        if colors.shape[1] == 3:
            colors = np.concatenate([colors, np.ones((len(colors), 1), np.float32)], axis=1)
        attr = mesh.color_attributes.new(name="Col", type="FLOAT_COLOR", domain="POINT")
        attr.data.foreach_set("color", np.ascontiguousarray(colors).ravel())
        mesh.color_attributes.active_color = attr
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    if material is None:
        material = attribute_material("HPS_point_colours")
    mesh.materials.append(material)
    mod = obj.modifiers.new("HPS_points", "NODES")
    mod.node_group = point_display_group()
    group = mod.node_group
    for item in group.interface.items_tree:
        if getattr(item, "in_out", None) == "INPUT" and item.name == "Radius":
            mod[item.identifier] = float(radius)
        elif getattr(item, "in_out", None) == "INPUT" and item.name == "Material":
            mod[item.identifier] = material
    return obj
