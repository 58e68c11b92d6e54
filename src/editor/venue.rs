//! The venue in 3-D: every obstacle's surface as a lit, flat-shaded mesh, the floor, a metre
//! grid with 5 m major lines, the flyable box and an axes gizmo at the origin.

use bevy::asset::RenderAssetUsages;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::prelude::*;
use nalgebra::Vector3;

use super::convert::to_bevy;
use super::state::Doc;
use crate::world::World;

/// Marks the entities made from the venue (replaced when the venue changes).
#[derive(Component)]
pub struct VenueEntity;

/// The venue drawn: meshes, lights, grid.
pub struct VenuePlugin;

impl Plugin for VenuePlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ClearColor(Color::srgb(0.11, 0.12, 0.14)))
            .insert_resource(GlobalAmbientLight { color: Color::WHITE, brightness: 350.0, ..default() })
            .add_systems(Update, (respawn_venue, draw_grid).in_set(super::EditorSet::Draw));
    }
}

/// The flat-shaded mesh of one obstacle (vertices repeated per triangle so each face keeps
/// its own normal: boxes and machines read as solids).
pub fn obstacle_mesh(world: &World, i: usize) -> Option<Mesh> {
    let m = world.surface(i)?;
    let mut pos = Vec::with_capacity(m.triangles.len() * 3);
    let mut nrm = Vec::with_capacity(m.triangles.len() * 3);
    for t in &m.triangles {
        let [a, b, c] = t.map(|k| m.vertices[k as usize]);
        let n = (b - a).cross(&(c - a));
        let n = if n.norm() > 0.0 { n.normalize() } else { Vector3::z() };
        for p in [a, b, c] {
            pos.push(to_bevy(&p).to_array());
            nrm.push(to_bevy(&n).to_array());
        }
    }
    let n = pos.len() as u32;
    Some(
        Mesh::new(PrimitiveTopology::TriangleList, RenderAssetUsages::default())
            .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, pos)
            .with_inserted_attribute(Mesh::ATTRIBUTE_NORMAL, nrm)
            .with_inserted_indices(Indices::U32((0..n).collect())),
    )
}

/// A colour per obstacle from its name (trees green-brown, walls and partitions light, the rest
/// steel), so a venue reads at a glance.
fn obstacle_color(name: &str) -> Color {
    let n = name.to_ascii_lowercase();
    // Canopies first: the forest names them "tree N canopy".
    if n.contains("canopy") || n.contains("crown") || n.contains("leaf") {
        Color::srgb(0.25, 0.45, 0.25)
    } else if n.contains("trunk") || n.contains("tree") {
        Color::srgb(0.45, 0.36, 0.26)
    } else if n.contains("wall") || n.contains("partition") || n.contains("ceiling") {
        Color::srgb(0.62, 0.62, 0.60)
    } else if n.contains("pipe") || n.contains("duct") {
        Color::srgb(0.55, 0.42, 0.30)
    } else {
        Color::srgb(0.50, 0.54, 0.60)
    }
}

fn respawn_venue(
    mut commands: Commands,
    doc: Res<Doc>,
    existing: Query<Entity, With<VenueEntity>>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut shown: Local<Option<std::sync::Arc<World>>>,
) {
    // The venue drawn is kept, so its address is never reused by another while it is compared.
    if shown.as_ref().is_some_and(|w| std::sync::Arc::ptr_eq(w, &doc.world)) {
        return;
    }
    *shown = Some(doc.world.clone());
    for e in &existing {
        commands.entity(e).despawn();
    }
    let w = &doc.world;
    for (i, o) in w.scene.obstacles.iter().enumerate() {
        let Some(mesh) = obstacle_mesh(w, i) else { continue };
        let name = o.name.clone().unwrap_or_else(|| format!("obstacle {i}"));
        let mat = StandardMaterial { base_color: obstacle_color(&name), perceptual_roughness: 0.85, ..default() };
        commands.spawn((
            Mesh3d(meshes.add(mesh)),
            MeshMaterial3d(materials.add(mat)),
            Transform::IDENTITY,
            VenueEntity,
            Name::new(name),
        ));
    }
    // The floor: the bottom face of the bounds.
    let (lo, hi) = (Vector3::from(w.scene.bounds.min), Vector3::from(w.scene.bounds.max));
    let size = hi - lo;
    let centre = Vector3::new((lo.x + hi.x) * 0.5, (lo.y + hi.y) * 0.5, lo.z - 0.01);
    commands.spawn((
        Mesh3d(meshes.add(Cuboid::new(size.x as f32, 0.02, size.y as f32))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.20, 0.21, 0.23),
            perceptual_roughness: 1.0,
            ..default()
        })),
        Transform::from_translation(to_bevy(&centre)),
        VenueEntity,
    ));
    // One sun, no shadows (software rendering: shadow maps cost more than the whole scene).
    commands.spawn((
        DirectionalLight { illuminance: 9000.0, shadow_maps_enabled: false, ..default() },
        Transform::from_translation(to_bevy(&(centre + Vector3::new(-10.0, -20.0, 30.0))))
            .looking_at(to_bevy(&centre), Vec3::Y),
        VenueEntity,
    ));
}

fn draw_grid(doc: Res<Doc>, mut gizmos: Gizmos) {
    let b = &doc.world.scene.bounds;
    let z = b.min[2] + 0.005;
    let (minor, major) = (Color::srgba(1.0, 1.0, 1.0, 0.06), Color::srgba(1.0, 1.0, 1.0, 0.18));
    let (x0, x1, y0, y1) =
        (b.min[0].ceil() as i64, b.max[0].floor() as i64, b.min[1].ceil() as i64, b.max[1].floor() as i64);
    for x in x0..=x1 {
        let c = if x % 5 == 0 { major } else { minor };
        gizmos.line(to_bevy(&Vector3::new(x as f64, b.min[1], z)), to_bevy(&Vector3::new(x as f64, b.max[1], z)), c);
    }
    for y in y0..=y1 {
        let c = if y % 5 == 0 { major } else { minor };
        gizmos.line(to_bevy(&Vector3::new(b.min[0], y as f64, z)), to_bevy(&Vector3::new(b.max[0], y as f64, z)), c);
    }
    // The flyable box's edges.
    let (lo, hi) = (Vector3::from(b.min), Vector3::from(b.max));
    let corner = |i: usize| {
        Vector3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        )
    };
    for i in 0..8 {
        for bit in [1, 2, 4] {
            if i & bit == 0 {
                gizmos.line(to_bevy(&corner(i)), to_bevy(&corner(i | bit)), Color::srgba(0.6, 0.8, 1.0, 0.25));
            }
        }
    }
    // Axes at the origin: x red, y green, z blue, 1 m.
    let o = Vector3::new(lo.x.max(0.0).min(hi.x), lo.y.max(0.0).min(hi.y), z);
    for (d, c) in [
        (Vector3::x(), Color::srgb(0.9, 0.2, 0.2)),
        (Vector3::y(), Color::srgb(0.2, 0.8, 0.2)),
        (Vector3::z(), Color::srgb(0.3, 0.4, 1.0)),
    ] {
        gizmos.arrow(to_bevy(&o), to_bevy(&(o + d)), c);
    }
}
