#version 430
// The glass pass of the full warp (docs/layers.md "Refraction"): over the glass pixels
// warp_blend.glsl listed (display index, source index), the glass's colour from the view ray
// met on the surface the reference describes there: its reflection (searched where the glass
// reflects more than faintly), the light through it (the refraction searches) and Fresnel's
// split between them, in place of the reference's composite the blend wrote. A pass of its
// own, so that the blend program stays as lean as without glass (searches inlined there made
// every pixel of it slower on llvmpipe, glass or not) and its workgroups hold glass only.
// Defines: GLASS_GROUP (invocations per workgroup), HAS_GLASS, GLASS_SEARCH and the full
// method's (warp_blend.glsl).

layout(local_size_x = GLASS_GROUP) in;

#include "reference.glsl"

layout(std430, binding = COLOR_BINDING) buffer Output { vec4 output_color[]; };
layout(std430, binding = DIAGNOSTICS_BINDING) writeonly buffer Diagnostics { vec4 diagnostics[]; };
layout(std430, binding = GLASS_PIXELS_BINDING) readonly buffer GlassPixels { uint glass_pixels[]; };

uniform ivec2 out_size;
uniform vec3 eye;
uniform float threshold_chord;
uniform float exit_chord;
uniform float max_step;
uniform float thesis_rate;
uniform float max_travel;
uniform vec3 view_forward;
uniform vec3 view_right;
uniform vec3 view_up;

const float INVALID = 4.0;
// A refraction search fails (the pixel keeps the reference's light through) only past this
// many times the reflection's threshold: measured, the light a search found that far off
// is still nearer the truth than the reference's at the surface (BENCHMARKS.md "Refraction
// in the warp").
const float GLASS_FAIL_SHARE = 3.0;

#include "reflection_lookup.glsl"
#include "warp_search.glsl"

// Where the display ray meets the glass: the surface the reference texels around it describe,
// fitted as a sphere of their mean curvature.

// The shading normal at `point`, bilinear over the reference texels around it that lie on
// the same object (`fallback` where none does). The source texel's own normal is up to a
// pixel off, which the glass bends into an error many pixels wide where the light ends.
vec3 normal_at(vec3 point, uvec4 g, vec3 fallback) {
    vec2 coords = reference_texel_coords(point);
    ivec2 base = ivec2(floor(coords));
    vec2 f = coords - vec2(base);
    vec3 sum = vec3(0.0);
    for (int j = 0; j < 2; ++j) {
        for (int i = 0; i < 2; ++i) {
            ivec2 texel = base + ivec2(i, j);
            if (any(lessThan(texel, ivec2(0))) || any(greaterThanEqual(texel, ref_size))) continue;
            uvec4 other = geometry_at(texel);
            if ((other.w & ID_MASK) != (g.w & ID_MASK)) continue;
            float w = (i == 1 ? f.x : 1.0 - f.x) * (j == 1 ? f.y : 1.0 - f.y);
            sum += w * shading_normal(texel, other);
        }
    }
    return dot(sum, sum) > 1e-12 ? normalize(sum) : fallback;
}

// One edge's share of a cell's curvature: (its curvature, 1), or zero where a sample is
// missing (a zero normal) or the two coincide.
vec2 edge_curvature(vec3 point_a, vec3 point_b, vec3 normal_a, vec3 normal_b) {
    vec3 step_point = point_a - point_b;
    float length2 = dot(step_point, step_point);
    bool usable = dot(normal_a, normal_a) > 0.0 && dot(normal_b, normal_b) > 0.0 && length2 > 1e-14;
    return usable ? vec2(dot(normal_a - normal_b, step_point) / length2, 1.0) : vec2(0.0);
}

// Where a ray from `origin` along `dir` meets the surface that four samples describe (their
// points and unit normals, bilinear weights; a zero normal: no sample), and the normal there:
// the surface taken near them as a sphere of their mean curvature (a plane where flat).
// Where a sample lies along the ray this is that sample; where none does it extends the
// surface the samples describe. False where the ray runs along the surface.
bool meet_surface(vec3 points[4], vec3 normals[4], float weights[4], vec3 origin, vec3 dir,
                  out vec3 point, out vec3 normal) {
    point = vec3(0.0);
    normal = vec3(0.0);
    for (int i = 0; i < 4; ++i) {
        point += weights[i] * points[i];
        normal += weights[i] * normals[i];
    }
    if (dot(normal, normal) < 1e-12) return false;
    normal = normalize(normal);
    // Curvature along the cell's four edges: (change of normal . change of point) / |change
    // of point|^2, positive where the surface bulges toward its normal.
    vec2 curvature = edge_curvature(points[0], points[1], normals[0], normals[1])
                   + edge_curvature(points[2], points[3], normals[2], normals[3])
                   + edge_curvature(points[0], points[2], normals[0], normals[2])
                   + edge_curvature(points[1], points[3], normals[1], normals[3]);
    float mean_curvature = curvature.y > 0.0 ? curvature.x / curvature.y : 0.0;
    float across = dot(normal, dir);
    if (abs(across) <= 1e-3) return false;
    // The ray's distance to the surface dot(n, q) + curvature / 2 |q|^2 = 0 (q: from the
    // samples' mean point), from the plane's answer by two Newton steps.
    float s = dot(normal, point - origin) / across;
    for (int k = 0; k < 2; ++k) {
        vec3 q = origin + s * dir - point;
        float slope = across + mean_curvature * dot(dir, q);
        s -= abs(slope) < 1e-4 ? 0.0 : (dot(normal, q) + 0.5 * mean_curvature * dot(q, q)) / slope;
    }
    vec3 met = origin + s * dir;
    normal = normalize(normal + mean_curvature * (met - point));
    point = met;
    return true;
}

// The display ray met on the glass near `point`: the surface the reference texels around
// `point`'s projection describe, those on the same object (false where none is).
bool front_surface(vec3 point, uvec4 g, vec3 ray, out vec3 met, out vec3 normal) {
    vec2 coords = reference_texel_coords(point);
    ivec2 base = ivec2(floor(coords));
    vec2 f = coords - vec2(base);
    vec3 points[4];
    vec3 normals[4];
    float weights[4];
    float total = 0.0;
    for (int k = 0; k < 4; ++k) {
        ivec2 texel = clamp(base + ivec2(k & 1, k >> 1), ivec2(0), ref_size - 1);
        uvec4 other = geometry_at(texel);
        bool same = (other.w & ID_MASK) == (g.w & ID_MASK);
        points[k] = texel_position(other, texel).xyz;
        normals[k] = same ? shading_normal(texel, other) : vec3(0.0);
        float w = ((k & 1) == 1 ? f.x : 1.0 - f.x) * ((k >> 1) == 1 ? f.y : 1.0 - f.y);
        weights[k] = same ? w : 0.0;
        total += weights[k];
    }
    if (total < 1e-6) return false;
    for (int k = 0; k < 4; ++k) weights[k] /= total;
    return meet_surface(points, normals, weights, eye, ray, met, normal);
}


// The point `point` and unit normal `normal` where the display `ray` meets the glass of the
// source texel (`g` its words): the ray through the texel's tangent plane (the texel's own
// point is up to a pixel off the ray, which the glass bends into more), then met on the
// surface the texels around that point describe, normals bilinear where that fails.
void glass_point(ivec2 source_texel, uvec4 g, vec3 ray, out vec3 point, out vec3 normal) {
    normal = shading_normal(source_texel, g);
    point = texel_position(g, source_texel).xyz;
    float across = dot(normal, ray);
    if (abs(across) > 1e-3) {
        float t = dot(normal, point - eye) / across;
        if (t > 0.0) point = eye + t * ray;
    }
    vec3 met, met_normal;
    if (front_surface(point, g, ray, met, met_normal)) {
        point = met;
        normal = met_normal;
    } else {
        normal = normal_at(point, g, normal);
    }
}

// A stored end this near the new ray (chord between unit directions: at rest, float rounding)
// is the new path's own.
const float EXPLAINED_CHORD = 3e-5;

// Glass pixels whose reflected share (Fresnel's, with the reflectivity) is below this keep
// the reference's reflection: measured, searching it changes refractive PSNR by under 0.1 dB
// (BENCHMARKS.md "Refraction: what was tried"), and the search is most of a glass pixel's
// work.
const float FAINT_REFLECTION = 0.1;
bool faint_glass(ivec2 source_texel, uvec4 g) {
    vec3 from_eye = normalize(texel_position(g, source_texel).xyz - eye);
    vec4 material = glass_material(g);
    float f = fresnel(abs(dot(from_eye, shading_normal(source_texel, g))), 1.0, material.y);
    return mix(reflectivity(g), f, material.x) < FAINT_REFLECTION;
}

// The outward normal at a texel's stored exit (zero if it has none to match).
vec3 stored_exit_normal(ivec2 texel) {
    vec4 normal = texelFetch(ref_exit_normals, texel, 0);
    return normal.w > 0.0 ? normal.xyz : vec3(0.0);
}

// Where the inside ray from `origin` along `inside` leaves, and the outward normal there,
// from the exit cell the first search found: the cell's exits met as a surface. Where a stored
// exit lies along the ray this is that exit; where none does (the reference's paths never
// left through that part of the surface: the outer ring of a sphere after a sideways move) it
// extends the surface the cell's exits and normals describe.
bool exit_of_cell(Lookup cell, vec3 origin, vec3 inside, out vec3 exit_point, out vec3 outward) {
    ivec2 corners[4] = ivec2[4](cell.base, cell.base + ivec2(1, 0), cell.base + ivec2(0, 1),
                                cell.base + ivec2(1, 1));
    float weights[4] = float[4](cell.weights.x, cell.weights.y, cell.weights.z, cell.weights.w);
    vec3 points[4];
    vec3 normals[4];
    for (int i = 0; i < 4; ++i) {
        corners[i] = min(corners[i], ref_size - 1);
        points[i] = texelFetch(ref_exits, corners[i], 0).xyz;
        normals[i] = stored_exit_normal(corners[i]);
    }
    return meet_surface(points, normals, weights, origin, inside, exit_point, outward);
}

// The texel of a look-up's cell with the largest weight.
ivec2 heaviest_corner(Lookup cell) {
    vec4 w = cell.weights;
    ivec2 offset = w.x >= max(w.y, max(w.z, w.w)) ? ivec2(0, 0)
                 : w.y >= max(w.z, w.w)            ? ivec2(1, 0)
                 : w.z >= w.w                      ? ivec2(0, 1) : ivec2(1, 1);
    return min(cell.base + offset, ref_size - 1);
}

// The refracted colour a display pixel sees through glass (docs/layers.md "Refraction"): the
// reference texel whose stored path explains the new view ray, found as the reflection is, by
// the same search over different points. A solid takes two searches: the texel whose exit
// point lies along the new inside ray from x' (the exit then met on the surface the found
// cell describes), then, from that exit, the texel whose end lies along the new leaving ray.
// A sheet takes the second alone, from x' along the view ray. The light that leaves is then
// taken where the reference sees the leaving ray meet the scene (reference.glsl, seen_along).
// Held paths keep their light on the surface.
vec3 through_glass(ivec2 source_texel, uvec4 g, vec3 view_dir, vec3 normal) {
    if (held(g)) return refracted_color_at(source_texel);
    vec4 material = glass_material(g);
    vec3 origin = surface_point;
    vec3 along = view_dir;
    vec2 start = vec2(source_texel) + 0.5;
    vec2 uv;
    float error;
    int steps;
    float leaving_share = 1.0;
    bool unfolded_exit = false;
    if (material.z < 0.5) {
        vec3 inside = refract(view_dir, normal, 1.0 / material.y);
        lookup_layer = 1;
        Lookup exit_cell = search(start, inside, uv, error, steps);
        lookup_layer = 0;
        if (error >= GLASS_FAIL_SHARE * threshold_chord) return refracted_color_at(source_texel);
        vec3 outward;
        if (!exit_of_cell(exit_cell, origin, inside, origin, outward)) {
            return refracted_color_at(source_texel);
        }
        along = refract(inside, -outward, material.y);
        float f_exit = fresnel(dot(inside, outward), material.y, 1.0);
        leaving_share = f_exit < MIN_INSIDE_REFLECTION ? 1.0 : 1.0 - f_exit;  // as the raytrace's
        if (dot(along, along) <= 0.0) {  // reflected totally inside for this view
            return refracted_color_at(source_texel);
        }
        start = uv;
        unfolded_exit = unfolded(geometry_at(heaviest_corner(exit_cell)));
        end_unfolded = int(unfolded_exit);
    }
    // Where the reference sees the leaving ray meet the scene directly (an unfolded ray runs
    // through the scene's mirror image): found also where no stored end lies along the new
    // ray, and denser there than the texels through the glass are.
    vec3 marched = vec3(0.0);
    float reach = 0.0;
    bool met = !unfolded_exit && seen_along(origin, along, g.w & ID_MASK, marched, reach);
    surface_point = origin;
    lookup_layer = 2;
    Lookup end_cell = search(start, along, uv, error, steps);
    lookup_layer = 0;
    end_unfolded = -1;
    vec3 here = refracted_color_at(source_texel);
    if (error >= GLASS_FAIL_SHARE * threshold_chord) {  // (the share reflected inside: here)
        return met ? mix(here, marched, leaving_share) : here;
    }
    vec3 color = vec3(0.0);
    ivec2 base = end_cell.base;
    ivec2 far_corner = min(base + 1, ref_size - 1);
    ivec2 corners[4] = ivec2[4](base, ivec2(far_corner.x, base.y), ivec2(base.x, far_corner.y),
                                far_corner);
    float weights[4] = float[4](end_cell.weights.x, end_cell.weights.y, end_cell.weights.z,
                                end_cell.weights.w);
    vec3 end_point = vec3(0.0);
    vec3 seen_mix = vec3(0.0);
    bool all_seen = true;
    for (int i = 0; i < 4; ++i) {
        color += weights[i] * refracted_color_at(corners[i]);
        if (weights[i] <= 0.0) continue;
        vec4 seen = texelFetch(ref_seen_ends, corners[i], 0);
        all_seen = all_seen && seen.w > 0.0;
        seen_mix += weights[i] * seen.rgb;
        end_point += weights[i] * texelFetch(ref_ends, corners[i], 0).xyz;
    }
    // A texel whose own end lies on the new ray (at rest, the source texel) keeps its light:
    // its path is the new one. Else the share of the light that left at the exit is taken
    // where the ray first meets the scene in the reference's view, in place of what the
    // reference sees at the cell's ends: at the found end where the reference sees it and the
    // march met nothing before it (the march may step over a surface the ray crosses within
    // one step), else where the march met the scene.
    vec4 w = end_cell.weights;
    bool explained = error < EXPLAINED_CHORD && max(max(w.x, w.y), max(w.z, w.w)) > 0.999;
    vec3 seen_here;
    bool at_end = (explained || !(met && reach < 0.99 * dot(end_point - origin, along)))
               && seen_in_reference(end_point, seen_here);
    met = met && !explained;
    seen_here = at_end ? seen_here : marched;
    if (all_seen && (at_end || met)) return color + leaving_share * (seen_here - seen_mix);
    // Where the reference does not see all of the cell's ends (it straddles what the
    // reference cannot see), the found end is no guide: the march's point is taken if any.
    return met ? mix(color, marched, leaving_share) : color;
}

// The reflection the display pixel sees in glass at `point` along `ray` (unit `normal`): the
// reference's own at the source texel where the glass reflects little (faint_glass), else the
// texel whose reflected point lies along the mirrored ray, found as the blend finds a
// mirror's (from the source texel; kept only where it beats the source texel's).
vec3 reflection_in_glass(ivec2 source_texel, uint source, uvec4 g, vec3 ray, vec3 normal,
                         int here) {
    vec3 stored = reflected_color_of(colors_at(source_texel));
    if (faint_glass(source_texel, g)) return stored;
    vec3 r = reflect(ray, normal);
    float error_source = texel_error(source, r);
    vec2 uv;
    float error;
    int steps;
    lookup_layer = 0;
    Lookup best = search(texel_uv(source), r, uv, error, steps);
    bool failed = error >= threshold_chord;
    float angle = 2.0 * asin(clamp(0.5 * min(error, error_source), 0.0, 1.0));
    diagnostics[here] = vec4(float(steps), angle, failed ? 1.0 : 0.0, 1.0);
    return error < error_source ? reflected_color(best) : stored;
}

void main() {
    uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;  // rows of groups
    uint slot = group * gl_WorkGroupSize.x + gl_LocalInvocationIndex;
    if (slot >= glass_pixels[0]) return;
    int here = int(glass_pixels[1u + 2u * slot]);
    ivec2 pixel = ivec2(here % out_size.x, here / out_size.x);
    uint source = glass_pixels[2u + 2u * slot];
    ivec2 source_texel = texel_of(source);
    uvec4 g = geometry_at(source_texel);
    vec2 ndc = vec2((float(pixel.x) + 0.5) / float(out_size.x) * 2.0 - 1.0,
                    1.0 - (float(pixel.y) + 0.5) / float(out_size.y) * 2.0);
    vec3 ray = normalize(view_forward + ndc.x * view_right + ndc.y * view_up);
    vec3 normal;
    glass_point(source_texel, g, ray, surface_point, normal);
    vec3 reflected = reflection_in_glass(source_texel, source, g, ray, normal, here);
    vec4 material = glass_material(g);
    float f = fresnel(abs(dot(ray, normal)), 1.0, material.y);
    normal = dot(ray, normal) > 0.0 ? -normal : normal;  // seen from the other side
    vec3 through = through_glass(source_texel, g, ray, normal);
    vec3 opaque = mix(diffuse_color(colors_at(source_texel)), reflected, reflectivity(g));
    output_color[here].rgb = mix(opaque, mix(through, reflected, f), material.x);
}
