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
#include "glass_surface.glsl"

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
// A sheet takes the second alone, from x' along the view ray. Held paths keep their light on
// the surface.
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
        end_unfolded = int(unfolded(geometry_at(heaviest_corner(exit_cell))));
    }
    surface_point = origin;
    lookup_layer = 2;
    Lookup end_cell = search(start, along, uv, error, steps);
    lookup_layer = 0;
    end_unfolded = -1;
    if (error >= GLASS_FAIL_SHARE * threshold_chord) return refracted_color_at(source_texel);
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
    // The share of that light that left at the exit, sampled where the reference sees the
    // found end directly: denser there than the texels through the glass are.
    vec3 seen_here;
    if (all_seen && seen_in_reference(end_point, seen_here)) {
        color += leaving_share * (seen_here - seen_mix);
    }
    return color;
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
