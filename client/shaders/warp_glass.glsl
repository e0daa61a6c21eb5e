#version 430
// The glass pass of the full warp (docs/layers.md "Refraction"): over the glass pixels
// warp_blend.glsl listed (display index, source index), the light through the glass that the
// refraction searches find takes the place of the reference's light in the colour the blend
// wrote: + transmission * (1 - F) * (found - reference's). A pass of its own, so that the blend
// program stays as lean as without glass (the searches inlined there made every pixel of it
// slower on llvmpipe, glass or not) and its workgroups hold glass pixels only.
// Defines: GLASS_GROUP (invocations per workgroup), HAS_GLASS, GLASS_SEARCH and the full
// method's (warp_blend.glsl).

layout(local_size_x = GLASS_GROUP) in;

#include "reference.glsl"

layout(std430, binding = COLOR_BINDING) buffer Output { vec4 output_color[]; };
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

// The refracted colour a display pixel sees through glass (docs/layers.md "Refraction"): the
// reference texel whose stored path explains the new view ray, found as the reflection is, by
// the same search over different points. A solid takes two searches: the texel whose exit
// point lies along the new inside ray from x', then, from that exit, the texel whose end lies
// along the new leaving ray (the exit normal read off the stored directions). A sheet takes
// the second alone, from x' along the view ray. Held paths keep their light on the surface.
vec3 through_glass(ivec2 source_texel, uvec4 g, vec3 view_dir, vec3 normal) {
    if (held(g)) return refracted_color_at(source_texel);
    vec4 material = glass_material(g);
    vec3 origin = surface_point;
    vec3 along = view_dir;
    vec2 start = vec2(source_texel) + 0.5;
    vec2 uv;
    float error;
    int steps;
    if (material.z < 0.5) {
        vec3 inside = refract(view_dir, normal, 1.0 / material.y);
        lookup_layer = 1;
        Lookup exit_cell = search(start, inside, uv, error, steps);
        if (error >= GLASS_FAIL_SHARE * threshold_chord) {
            lookup_layer = 0;
            return refracted_color_at(source_texel);
        }
        // The cell's exit point and the stored path of its heaviest texel.
        ivec2 corners[4] = ivec2[4](exit_cell.base, exit_cell.base + ivec2(1, 0),
                                    exit_cell.base + ivec2(0, 1), exit_cell.base + ivec2(1, 1));
        float weights[4] = float[4](exit_cell.weights.x, exit_cell.weights.y, exit_cell.weights.z,
                                    exit_cell.weights.w);
        vec3 exit_point = vec3(0.0);
        int heaviest = 0;
        for (int i = 0; i < 4; ++i) {
            ivec2 texel = min(corners[i], ref_size - 1);
            corners[i] = texel;
            exit_point += weights[i] * texelFetch(ref_exits, texel, 0).xyz;
            if (weights[i] > weights[heaviest]) heaviest = i;
        }
        ivec2 texel = corners[heaviest];
        uvec4 stored = geometry_at(texel);
        vec4 stored_exit, stored_end;
        glass_path(texel, stored, stored_exit, stored_end);
        vec3 stored_inside = refract(ref_ray(texel), shading_normal(texel, stored), 1.0 / material.y);
        vec3 stored_leaving = stored_end.w == 0.0 ? stored_end.xyz
                                                  : normalize(stored_end.xyz - stored_exit.xyz);
        along = leaving_direction(inside, stored_inside, stored_leaving, material.y);
        if (dot(along, along) <= 0.0) {  // reflected totally inside for this view
            lookup_layer = 0;
            return refracted_color_at(source_texel);
        }
        origin = exit_point;
        start = uv;
    }
    surface_point = origin;
    lookup_layer = 2;
    Lookup end_cell = search(start, along, uv, error, steps);
    lookup_layer = 0;
    if (error >= GLASS_FAIL_SHARE * threshold_chord) return refracted_color_at(source_texel);
    vec3 color = vec3(0.0);
    ivec2 base = end_cell.base;
    ivec2 far_corner = min(base + 1, ref_size - 1);
    color += end_cell.weights.x * refracted_color_at(base);
    color += end_cell.weights.y * refracted_color_at(ivec2(far_corner.x, base.y));
    color += end_cell.weights.z * refracted_color_at(ivec2(base.x, far_corner.y));
    color += end_cell.weights.w * refracted_color_at(far_corner);
    return color;
}

void main() {
    uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;  // rows of groups
    uint slot = group * gl_WorkGroupSize.x + gl_LocalInvocationIndex;
    if (slot >= glass_pixels[0]) return;
    int here = int(glass_pixels[1u + 2u * slot]);
    ivec2 pixel = ivec2(here % out_size.x, here / out_size.x);
    ivec2 source_texel = texel_of(glass_pixels[2u + 2u * slot]);
    uvec4 g = geometry_at(source_texel);
    vec3 normal = shading_normal(source_texel, g);
    // The display pixel's own ray, met where it crosses the source texel's tangent plane (the
    // texel's point is up to a pixel off that ray, which the glass bends into more).
    vec2 ndc = vec2((float(pixel.x) + 0.5) / float(out_size.x) * 2.0 - 1.0,
                    1.0 - (float(pixel.y) + 0.5) / float(out_size.y) * 2.0);
    vec3 ray = normalize(view_forward + ndc.x * view_right + ndc.y * view_up);
    surface_point = texel_position(g, source_texel).xyz;
    vec3 view_dir = normalize(surface_point - eye);
    float across = dot(normal, ray);
    if (abs(across) > 1e-3) {
        float t = dot(normal, surface_point - eye) / across;
        if (t > 0.0) {
            surface_point = eye + t * ray;
            view_dir = ray;
        }
    }
    vec4 material = glass_material(g);
    float f = fresnel(abs(dot(ray, normal)), 1.0, material.y);  // as the blend's
    normal = dot(view_dir, normal) > 0.0 ? -normal : normal;  // seen from the other side
    vec3 through = through_glass(source_texel, g, view_dir, normal);
    vec3 stored = refracted_color_at(source_texel);
    output_color[here].rgb += material.x * (1.0 - f) * (through - stored);
}
