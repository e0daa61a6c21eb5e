// The reflection look-up of the search (warp_blend.glsl, METHOD_FULL): reference texels seen
// as directions from the current pixel's surface point x', blended over a cell with their
// derivatives, the chord error against the wanted direction, the cell's reflected colour and,
// for EDGE_FALLBACK, whether the cell straddles a reflected edge. Needs reference.glsl and
// INVALID.
vec3 surface_point;  // x' of the current pixel (with glass: the origin of the look-ups)

#if defined GLASS_SEARCH
// The same look-ups serve the refraction searches (warp_glass.glsl): lookup_layer picks the
// points looked at (0: reflected hits, 1: where light leaves the glass, 2: where it ends).
int lookup_layer = 0;
// With lookup_layer 2, only the ends of paths unfolded as the found exit's were (0: not
// unfolded, 1: unfolded; -1: any): an unfolded path's end lies in the mirror image of the
// scene, which overlaps the scene itself.
int end_unfolded = -1;
vec4 point_at(ivec2 texel) {
    if (lookup_layer == 0) return hit_at(texel);
    if (lookup_layer == 1) return texelFetch(ref_exits, texel, 0);
    vec4 end = texelFetch(ref_ends, texel, 0);
    bool unfolded_end = end.w > 1.5;  // (warp_unpack.glsl adds 2 to an unfolded end's w)
    end.w -= unfolded_end ? 2.0 : 0.0;
    if (end_unfolded >= 0 && end.w >= 0.0 && int(unfolded_end) != end_unfolded) {
        return vec4(0.0, 0.0, 0.0, -1.0);
    }
    return end;
}
#else
vec4 point_at(ivec2 texel) { return hit_at(texel); }
#endif

// Direction from x' toward the reflected hit of reference texel `texel` (a direction if
// escaped); zero for texels that do not reflect (one fetch tells all three cases).
vec3 texel_direction(ivec2 texel) {
    vec4 hit = point_at(texel);
    if (hit.w < 0.0) return vec3(0.0);
    return hit.w == 0.0 ? hit.xyz : normalize(hit.xyz - surface_point);
}

float texel_error(uint index, vec3 r) {
    vec3 d = texel_direction(texel_of(index));
    return dot(d, d) > 0.0 ? length(d - r) : INVALID;
}

// The reflection direction looked up at continuous uv (texel centres at +0.5): bilinear over
// the cell's four texel directions (directions, not positions, so points at infinity mix
// correctly), normalised. Non-reflecting texels take the mean of the cell's others. With the
// value come its derivatives along u and v: the one-pixel differences of the texel directions
// through the bilinear weights, i.e. the search's one-pixel finite differences, exact within
// the cell. One evaluation reads four texels.
struct Lookup {
    vec3 direction;  // zero if no texel of the cell reflects
    vec3 d_du;
    vec3 d_dv;
    ivec2 base;
    vec4 weights;    // of texels (base), (+1, 0), (0, +1), (+1, +1); zero for non-reflecting
    bool edge;       // the cell's texels reflect different things (sky and hits, or far apart)
};

// Whether the reflected points of a cell's texels lie on different things: sky beside a hit
// (the silhouette of a reflected object against the sky, where a search finds an exact match
// that blends both though the display truly sees sky behind the edge) and, with EDGE_FALLBACK
// 2 (the broad fallback of --bounded), hits more than EDGE_RATIO apart in distance from the
// surface point. The default (1) leaves the latter alone: measured, they lost on the
// environment strafe and the grazing mirror (BENCHMARKS.md "The edge fallback as the default").
const float EDGE_RATIO = 1.5;
bool edge_cell(vec4 h00, vec4 h10, vec4 h01, vec4 h11) {
    vec4 w = vec4(h00.w, h10.w, h01.w, h11.w);
    bvec4 hit = equal(w, vec4(1.0));
    bvec4 sky = equal(w, vec4(0.0));
    if (any(hit) && any(sky)) return true;
    if (EDGE_FALLBACK != 2) return false;
    float low = 1e30, high = 0.0;
    vec4 hs[4] = vec4[4](h00, h10, h01, h11);
    for (int i = 0; i < 4; ++i) {
        if (hs[i].w != 1.0) continue;
        float d = length(hs[i].xyz - surface_point);
        low = min(low, d);
        high = max(high, d);
    }
    return high > EDGE_RATIO * low;
}

Lookup look_up(vec2 uv) {
    Lookup result;
    vec2 p = clamp(uv - 0.5, vec2(0.0), vec2(ref_size - 1));
    result.base = min(ivec2(floor(p)), max(ref_size - 2, ivec2(0)));
    vec2 f = clamp(p - vec2(result.base), 0.0, 1.0);
    ivec2 far_corner = min(result.base + 1, ref_size - 1);
    vec3 d00 = texel_direction(result.base);
    vec3 d10 = texel_direction(ivec2(far_corner.x, result.base.y));
    vec3 d01 = texel_direction(ivec2(result.base.x, far_corner.y));
    vec3 d11 = texel_direction(far_corner);
#if EDGE_FALLBACK >= 1
    result.edge = edge_cell(point_at(result.base), point_at(ivec2(far_corner.x, result.base.y)),
                            point_at(ivec2(result.base.x, far_corner.y)), point_at(far_corner));
#else
    result.edge = false;  // not looked at: the look-up stays four fetches
#endif
    vec4 valid = vec4(dot(d00, d00) > 0.0, dot(d10, d10) > 0.0, dot(d01, d01) > 0.0, dot(d11, d11) > 0.0);
    vec3 fill = d00 + d10 + d01 + d11;
    result.weights = vec4((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y) * valid;
    if (dot(fill, fill) <= 0.0) {
        result.direction = vec3(0.0);
        return result;
    }
    fill = normalize(fill);
    d00 = valid.x > 0.0 ? d00 : fill;
    d10 = valid.y > 0.0 ? d10 : fill;
    d01 = valid.z > 0.0 ? d01 : fill;
    d11 = valid.w > 0.0 ? d11 : fill;
    vec3 sum = mix(mix(d00, d10, f.x), mix(d01, d11, f.x), f.y);
    vec3 sum_du = mix(d10 - d00, d11 - d01, f.y);
    vec3 sum_dv = mix(d01 - d00, d11 - d10, f.x);
    float len = max(length(sum), 1e-6);
    result.direction = sum / len;
    result.d_du = (sum_du - result.direction * dot(result.direction, sum_du)) / len;
    result.d_dv = (sum_dv - result.direction * dot(result.direction, sum_dv)) / len;
    float total = dot(result.weights, vec4(1.0));
    result.weights = total > 0.0 ? result.weights / total : vec4(0.25);
    return result;
}

float lookup_error(Lookup lookup, vec3 r) {
    return dot(lookup.direction, lookup.direction) > 0.0 ? length(lookup.direction - r) : INVALID;
}

vec3 reflected_color(Lookup lookup) {
    ivec2 base = lookup.base;
    ivec2 far_corner = min(base + 1, ref_size - 1);
    vec3 color = vec3(0.0);
    if (lookup.weights.x > 0.0) color += lookup.weights.x * reflected_color_of(colors_at(base));
    if (lookup.weights.y > 0.0) color += lookup.weights.y * reflected_color_of(colors_at(ivec2(far_corner.x, base.y)));
    if (lookup.weights.z > 0.0) color += lookup.weights.z * reflected_color_of(colors_at(ivec2(base.x, far_corner.y)));
    if (lookup.weights.w > 0.0) color += lookup.weights.w * reflected_color_of(colors_at(far_corner));
    return color;
}
